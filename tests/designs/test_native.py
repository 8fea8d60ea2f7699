"""The C kernels: compiled once per source (hash-named), loaded, and clear errors."""

from __future__ import annotations

import pytest

from designs import native


def test_kernel_is_built_once_and_named_by_its_source(tmp_path, monkeypatch):
    monkeypatch.setenv("CARTPOLE_NATIVE_DIR", str(tmp_path))
    first = native.library_path("mpc_dual_as")
    mtime = first.stat().st_mtime_ns
    again = native.library_path("mpc_dual_as")
    assert again == first and again.stat().st_mtime_ns == mtime      # reused, not rebuilt
    assert first.parent == tmp_path and first.name.startswith("mpc_dual_as-")
    assert [p.name for p in tmp_path.iterdir()] == [first.name]      # no temporary left behind


def test_unknown_kernel_names_its_source(tmp_path, monkeypatch):
    monkeypatch.setenv("CARTPOLE_NATIVE_DIR", str(tmp_path))
    with pytest.raises(native.NativeBuildError, match="no_such_kernel.c"):
        native.library_path("no_such_kernel")


def test_quiet_c_output_discards_c_and_python_writes(capfd):
    import ctypes
    import sys

    libc = ctypes.CDLL(None)
    with native.quiet_c_output():
        libc.puts(b"from C")
        print("from Python", file=sys.stderr)
    print("after")
    out, err = capfd.readouterr()
    assert out == "after\n" and err == ""
