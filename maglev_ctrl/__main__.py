"""``python -m maglev_ctrl``: the ``maglev-ctrl`` command."""

from .cli import console

if __name__ == "__main__":
    console()
