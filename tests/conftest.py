"""Shared test setup."""

import pytest

from ohsn_common import paths


@pytest.fixture(autouse=True)
def _outputs_in_cwd(monkeypatch):
    # A developer's OHSN_HOME must not redirect the outputs that tests look for under tmp_path.
    monkeypatch.delenv(paths.HOME_ENV, raising=False)
