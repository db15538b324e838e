"""``python -m hstid.cli``: the same as the ``hstid`` command."""

from . import main

main()
