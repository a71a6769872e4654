"""Shared fixtures."""

import pytest


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory):
    """A folder with every FMU of fmu_src/ built once per session (``<Name>.fmu``)."""
    from fdi.fmi.build import build_fmus
    out = tmp_path_factory.mktemp("fmus")
    build_fmus(out)
    return out
