"""Model tests run single-threaded (see ``tests/models/_data.py``, ``one_thread``)."""

from tests.models._data import one_thread  # noqa: F401  (autouse fixture)
