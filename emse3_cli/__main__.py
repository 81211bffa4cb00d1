"""``python -m emse3_cli``: the ``emse3`` command line."""
from .cli import main

if __name__ == "__main__":
    main(prog_name="emse3")
