"""Shared test setup: CPU JAX and the small map / camera most mapping tests use."""

import atexit
import os
import shutil
import tempfile

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# A persistent compilation cache for this session only (a fresh directory, removed at exit;
# a cache the caller names is used as it is). The worker processes the suite starts (spawned
# generation pools, Ray workers, killed and resumed runs) would otherwise compile every program
# their parent compiled; with the cache they read it from disk (the Ray generation test: 30 s
# -> 13 s alone). Only the session's own tests write it, so nothing stale is ever read.
if not os.environ.get("JAX_COMPILATION_CACHE_DIR"):
    _cache_dir = tempfile.mkdtemp(prefix="spnav-test-jax-cache-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _cache_dir
    atexit.register(shutil.rmtree, _cache_dir, ignore_errors=True)

import jax  # noqa: E402
import pytest  # noqa: E402

from spnav_jax.camera import Camera  # noqa: E402
from spnav_jax.mapping import MapConfig  # noqa: E402

# Drop the compiled programs once the process holds this many memory mappings (the kernel's
# vm.max_map_count is 65,530 by default).
_MAPPINGS_LIMIT = 30_000


def _mappings() -> int:
    """Memory mappings of this process (0 where /proc is not available)."""
    try:
        with open("/proc/self/maps") as f:
            return sum(1 for _ in f)
    except OSError:
        return 0


@pytest.fixture(autouse=True, scope="module")
def _drop_compiled_programs():
    """After a test module, drop every compiled XLA program if mappings are running out.

    Each CPU executable keeps ~18 memory mappings of its own. The whole suite in one process
    compiles thousands of programs; it passed ``vm.max_map_count`` and crashed with a
    segmentation fault around the 570th test. Clearing only past a threshold keeps the
    programs that later modules share (recompiling them after every module cost minutes).
    """
    yield
    if _mappings() > _MAPPINGS_LIMIT:
        jax.clear_caches()


@pytest.fixture(scope="session")
def small_config() -> MapConfig:
    """A 96 x 96 map of 0.1 m cells centred on the world origin (9.6 m across)."""
    return MapConfig(size=96, resolution=0.1, max_depth_m=4.0)


@pytest.fixture(scope="session")
def small_camera() -> Camera:
    """64 x 48, 60 degree vertical FOV, 1.5 m up, level."""
    return Camera.from_fov(64, 48, 60.0, 1.5, 0.0)
