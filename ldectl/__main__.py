"""`python -m ldectl`: the same as the `ldectl` command."""

from ldectl.cli.main import run

run()
