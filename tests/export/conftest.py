from pathlib import Path

import pytest
from export_tables import Tables, make_tables


@pytest.fixture
def tables(tmp_path: Path) -> Tables:
    return make_tables(tmp_path / "tour")
