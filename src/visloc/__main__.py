"""`python -m visloc`: the same as the `visloc` command."""

from visloc.cli import main

main()
