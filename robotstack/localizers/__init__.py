"""Localizers: the hook specs, the localizer contract and the built-in localizers."""
