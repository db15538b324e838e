"""The package's public names: all reachable, and ``import hstid`` stays light."""

import subprocess
import sys

import hstid


def test_every_public_name_resolves():
    for name in hstid.__all__:
        assert getattr(hstid, name) is not None, name
    assert set(hstid.__all__) <= set(dir(hstid))


def test_import_and_help_do_not_load_the_numerics():
    code = (
        "import sys, hstid, hstid.cli; print(' '.join(m for m in "
        "('scipy', 'numba', 'torch', 'statsmodels') if m in sys.modules))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.strip()
    assert out == ""
