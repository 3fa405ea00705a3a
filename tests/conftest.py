import pytest
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def demo_site(tmp_path_factory):
    """The example plugin package, pip-installed into a temporary target (tests/plugin_util.py)."""
    from .plugin_util import install_demo
    target = tmp_path_factory.mktemp("demo") / "site"
    install_demo(target)
    return target


@pytest.fixture(scope="session")
def bad_site(tmp_path_factory):
    """Misbehaving and broken plugin packages (tests/plugin_util.py)."""
    from .plugin_util import write_bad_plugins
    site = tmp_path_factory.mktemp("bad") / "site"
    write_bad_plugins(site)
    return site
