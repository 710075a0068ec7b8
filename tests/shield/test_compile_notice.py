"""The notice the shield prints while numba compiles its kernels on first use."""

from shield.notice import compile_notice


def test_a_slow_load_says_it_compiles(capfd) -> None:
    """A block still running after `after_s` gets the notice, and a closing line once it is done."""
    with compile_notice("/the/cache", after_s=0.0) as said:
        assert said.wait(30)  # the timer thread prints while the block still runs
    err = capfd.readouterr().err
    assert "dexsafe: compiling the shield's numba kernels" in err and "cached afterwards in /the/cache" in err
    assert "dexsafe: shield kernels compiled in" in err


def test_a_fast_load_says_nothing(capfd) -> None:
    """A block done before `after_s` (the kernels came from numba's cache) prints nothing."""
    with compile_notice("/the/cache", after_s=600.0):
        pass
    assert capfd.readouterr().err == ""
