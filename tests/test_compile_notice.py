"""The one-line notice on a terminal while numba compiles (cli.common.compile_notice)."""

from __future__ import annotations

import io

import numba

from cli.common import COMPILE_NOTICE, compile_notice


class Terminal(io.StringIO):
    """A stream that says it is a terminal."""

    def isatty(self) -> bool:
        return True


def add_one(x: float) -> float:
    return x + 1


def test_compiling_in_the_block_is_announced_once_on_a_terminal() -> None:
    out = Terminal()
    kernel = numba.njit(add_one)  # a dispatcher of its own, no cache: it compiles
    with compile_notice(out):
        assert kernel(1) == 2
        assert kernel(1.5) == 2.5  # a second signature, a second compilation
    assert out.getvalue() == COMPILE_NOTICE + "\n"


def test_no_notice_for_a_kernel_already_compiled_nor_outside_the_block() -> None:
    kernel = numba.njit(add_one)
    kernel(1)
    out = Terminal()
    with compile_notice(out):
        kernel(2)
    numba.njit(add_one)(3)  # after the block: its listener is gone
    assert out.getvalue() == ""


def test_no_notice_on_a_pipe() -> None:
    stream = io.StringIO()  # isatty() is False, as for a pipe
    with compile_notice(stream):
        numba.njit(add_one)(1)
    assert stream.getvalue() == ""
