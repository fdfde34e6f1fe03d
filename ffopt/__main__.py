"""``python -m ffopt`` entry point."""

from ffopt.cli import main

main()
