"""Use cases: what each command does, composed from core, vision and io, minus the printing.

Every use case returns values; the command line (station.cli) prints them."""
