"""Tests of the control kernel's build (:mod:`keyframe_lfd.sim._kernel`)."""

from __future__ import annotations

import ctypes

import mujoco
import pytest

from keyframe_lfd.sim import _kernel


def test_build_makes_a_library_for_this_mujoco(tmp_path, monkeypatch):
    monkeypatch.setenv("KEYFRAME_LFD_KERNEL_DIR", str(tmp_path))
    path = _kernel.build()
    assert path.parent == tmp_path and mujoco.__version__ in path.name
    assert ctypes.CDLL(str(path)).kl_version() == mujoco.mj_version()
    assert _kernel.build() == path  # built once: the second call finds it
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]  # no temporary left


def test_a_changed_source_is_built_under_a_new_name(tmp_path, monkeypatch):
    monkeypatch.setenv("KEYFRAME_LFD_KERNEL_DIR", str(tmp_path))
    first = _kernel._target()
    src = tmp_path / "_control.c"
    src.write_text(_kernel._SOURCE.read_text() + "\n/* changed */\n")
    monkeypatch.setattr(_kernel, "_SOURCE", src)
    assert _kernel._target() != first


def test_no_compiler_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setenv("KEYFRAME_LFD_KERNEL_DIR", str(tmp_path))
    monkeypatch.setenv("CC", "no-such-compiler-xyz")
    with pytest.raises(_kernel.KernelBuildError, match="expected a C compiler.*no-such-compiler"):
        _kernel.build(force=True)


def test_a_failed_compilation_shows_the_compiler_output(tmp_path, monkeypatch):
    monkeypatch.setenv("KEYFRAME_LFD_KERNEL_DIR", str(tmp_path))
    src = tmp_path / "_control.c"
    src.write_text("this is not C;\n")
    monkeypatch.setattr(_kernel, "_SOURCE", src)
    with pytest.raises(_kernel.KernelBuildError, match="compiling _control.c failed"):
        _kernel.build()
    assert not list(tmp_path.glob("*.so"))  # the temporary is removed
