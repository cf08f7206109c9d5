"""The ``robotstack`` command line. Each command group lives in a module of its own and is
imported only when it is used."""
