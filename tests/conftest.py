from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SHARED_MAPS = ROOT.parent / "shared" / "maps"


@pytest.fixture
def shared_maps() -> Path:
    if not (SHARED_MAPS / "depot.yaml").is_file():
        pytest.skip("../shared/maps not present")
    return SHARED_MAPS


def pytest_sessionstart(session):
    """Compile the service's numba kernels once, here, before any test process starts a service
    (they are cached on disk then): on a fresh clone a service compiling them beside another test
    worker took 43 s to start, eating a real-time test's time. In the controlling process only
    (pytest-xdist starts its workers after this hook)."""
    if hasattr(session.config, "workerinput"):
        return
    from rovernav.service.config import parse_config
    from rovernav.service.navigator import Navigator
    for steering in ("skid", "car"):
        cfg = parse_config({"vehicle": {"mavlink": "udpin:127.0.0.1:0", "steering": steering},
                            "map": {"file": str(ROOT / "configs" / "maps" / "field30.txt")}}, "warm-up", ROOT)
        Navigator(cfg)
