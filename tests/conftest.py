from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SHARED_MAPS = ROOT.parent / "shared" / "maps"


@pytest.fixture
def shared_maps() -> Path:
    if not (SHARED_MAPS / "depot.yaml").is_file():
        pytest.skip("../shared/maps not present")
    return SHARED_MAPS
