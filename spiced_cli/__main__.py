"""`python -m spiced_cli` runs the same entry point as the `spiced` console script."""

from spiced_cli.app import main

main()
