"""`runtime._collector.paused`: the garbage collector off while a program traces and compiles,
back to what it was after, one pause shared by nested and concurrent ones."""

import gc
import threading

import pytest

from jaxswing.runtime import _collector


@pytest.fixture(autouse=True)
def _restore_collector():
    was = gc.isenabled()
    yield
    (gc.enable if was else gc.disable)()


def test_paused_turns_the_collector_off_and_back_on():
    gc.enable()
    with _collector.paused():
        assert not gc.isenabled()
        with _collector.paused():
            assert not gc.isenabled()
        assert not gc.isenabled()  # the outer pause still holds
    assert gc.isenabled()


def test_paused_leaves_a_collector_the_caller_turned_off_off():
    gc.disable()
    with _collector.paused():
        assert not gc.isenabled()
    assert not gc.isenabled()


def test_paused_restores_the_collector_when_the_block_raises():
    gc.enable()
    with pytest.raises(ValueError), _collector.paused():
        raise ValueError("inside")
    assert gc.isenabled()


def test_a_pause_in_another_thread_ends_with_the_last_one():
    gc.enable()
    entered, release = threading.Event(), threading.Event()

    def background():
        with _collector.paused():
            entered.set()
            release.wait(10)

    thread = threading.Thread(target=background)
    thread.start()
    assert entered.wait(10)
    with _collector.paused():
        pass
    assert not gc.isenabled()  # the background pause has not ended yet
    release.set()
    thread.join(10)
    assert gc.isenabled()
