"""The kernel build cache: a header the sources include keys the build folder, and is not compiled."""

from __future__ import annotations

from torch.utils import cpp_extension

from octosplat.core import native


def test_an_edited_header_gets_a_build_folder_of_its_own(tmp_path, monkeypatch):
    builds = []
    monkeypatch.setattr(cpp_extension, "load", lambda **kw: builds.append(kw) or object())
    monkeypatch.setattr(native, "_LOADED", {})
    monkeypatch.setenv("OCTOSPLAT_CACHE", str(tmp_path / "cache"))
    src, header = tmp_path / "k.cpp", tmp_path / "k.h"
    src.write_text('#include "k.h"\n')
    header.write_text("inline int f() { return 1; }\n")
    native.load_extension("octosplat_k", [src], headers=[header])
    native._LOADED.clear()
    native.load_extension("octosplat_k", [src], headers=[header])
    native._LOADED.clear()
    header.write_text("inline int f() { return 2; }\n")
    native.load_extension("octosplat_k", [src], headers=[header])
    first, same, edited = (b["build_directory"] for b in builds)
    assert first == same and edited != first
    assert all(b["sources"] == [str(src)] for b in builds)  # the header is only included
