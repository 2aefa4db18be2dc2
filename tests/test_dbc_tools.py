"""The shipped DBC as other CAN tools read it: canmatrix, cantools' C generator and a C compiler."""

from __future__ import annotations

import shutil
import subprocess
import sys

import cantools
import pytest

from dyrac.dbc import DEFAULT_DBC, load_protocol


def test_every_message_states_can_fd_and_brs_itself():
    """Per message, not through the attribute's default (tools that ignore defaults see it too)."""
    db = cantools.database.load_file(str(DEFAULT_DBC))
    for m in db.messages:
        attrs = m.dbc.attributes
        assert "VFrameFormat" in attrs and attrs["VFrameFormat"].value == 14, m.name  # StandardCAN_FD
        assert "CANFD_BRS" in attrs and int(attrs["CANFD_BRS"].value) == 1, m.name


def test_canmatrix_loads_every_frame_as_fd_with_its_length():
    canmatrix_formats = pytest.importorskip("canmatrix.formats")
    db = canmatrix_formats.loadp_flat(str(DEFAULT_DBC))
    protocol = load_protocol()
    frames = {f.arbitration_id.id: f for f in db.frames}
    assert set(frames) == set(protocol.by_id)
    for frame_id, codec in protocol.by_id.items():
        f = frames[frame_id]
        assert f.is_fd, f.name
        assert f.size == codec.length, f.name
        assert str(f.attributes.get("CANFD_BRS")) == "1", f.name


@pytest.mark.skipif(shutil.which("gcc") is None and shutil.which("cc") is None, reason="no C compiler")
@pytest.mark.slow
def test_cantools_c_source_compiles_without_warnings(tmp_path):
    cc = shutil.which("gcc") or shutil.which("cc")
    gen = subprocess.run([sys.executable, "-m", "cantools", "generate_c_source", str(DEFAULT_DBC),
                          "-o", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert gen.returncode == 0, gen.stderr
    source = tmp_path / f"{DEFAULT_DBC.stem}.c"
    assert source.exists()
    out = subprocess.run([cc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-c", str(source),
                          "-o", str(tmp_path / "dbc.o")], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
