"""``python -m robotstack`` runs the CLI."""

from robotstack.cli.main import main

main()
