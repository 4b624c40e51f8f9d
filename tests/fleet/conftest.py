"""Fixtures for the fleet tools' tests."""

from __future__ import annotations

import pytest

from fleet.observer import Observer


class FakeSession:
    """Just enough of a zenoh.Session for an Observer that is fed by hand (its callbacks)."""

    def declare_subscriber(self, *_args, **_kw):
        return self

    def liveliness(self):
        return self

    def undeclare(self):
        pass


@pytest.fixture
def observer():
    """A fleet Observer with no transport: a test calls its ``_on_*`` callbacks."""
    obs = Observer(FakeSession(), "default")
    yield obs
    obs.close()
