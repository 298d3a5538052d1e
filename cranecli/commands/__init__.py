"""Thin Typer commands: parse options, call into world/ learn/ evaluation/, print with rich."""
