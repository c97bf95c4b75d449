"""shearloop.output.atomic_file: a file is written whole or not at all."""
from __future__ import annotations

import pytest

from shearloop.output import atomic_file


def test_a_clean_block_replaces_the_file_whole(tmp_path):
    path = tmp_path / "sub" / "record.json"
    with atomic_file(path, "w", encoding="utf-8") as fh:
        fh.write("{}\n")
        assert not path.exists()  # readers never see a partial file
    assert path.read_text() == "{}\n" and path.stat().st_mode & 0o777 == 0o644
    assert [p.name for p in path.parent.iterdir()] == ["record.json"]


def test_a_failure_inside_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "table.csv"
    path.write_text("old\n")
    with pytest.raises(RuntimeError, match="disk on fire"):
        with atomic_file(path, "w") as fh:
            fh.write("half a ro")
            raise RuntimeError("disk on fire")
    assert path.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["table.csv"]
