import pytest

from mapl.dev.loopback import LoopbackLLM
from mapl.store.label_store import LabelStore


@pytest.fixture
def store(tmp_path):
    with LabelStore.open(tmp_path / "labels.sqlite") as s:
        yield s


@pytest.fixture
def loopback():
    with LoopbackLLM() as server:
        yield server
