"""Command-line interface. Each ``cli/<command>.py`` builds its parser and does I/O glue only."""
