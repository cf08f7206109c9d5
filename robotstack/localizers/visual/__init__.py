"""The built-in ``visual-sparse-map`` localizer: ORB front end, sparse maps, localization."""
