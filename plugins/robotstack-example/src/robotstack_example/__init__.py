"""The minimal robotstack localizer plugin of docs/plugins.md."""
