"""``ehas codegen --out`` and ``export_c`` write only where it is safe (issue #16, item 3).

Each refusal goes through the command line: exit 2 and one stderr line naming ``--out``,
before any controller is built.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import casadi as ca
import pytest

from ehas.cli import main
from ehas.design import codegen as cg
from ehas.design.codegen.folders import MARKER, write_file
from ehas.errors import ParameterError

ROOT = Path(__file__).resolve().parents[2]


def _codegen(capsys, out: str, *extra: str) -> tuple[int, str]:
    code = main(["codegen", "--controller", "skyhook@ideal", "--out", out, "--no-compile",
                 *extra])
    return code, capsys.readouterr().err


def _refused(capsys, out: str, *extra: str) -> str:
    code, err = _codegen(capsys, out, *extra)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "--out" in lines[0], (code, err)
    return lines[0]


def test_empty_root_and_repository_are_refused(capsys, monkeypatch, tmp_path) -> None:
    assert "empty path" in _refused(capsys, "")
    assert "root" in _refused(capsys, "/", "--force")
    monkeypatch.chdir(ROOT)
    assert "root of the repository" in _refused(capsys, ".", "--force")
    assert "root of the repository" in _refused(capsys, str(ROOT), "--force")
    # a folder whose pyproject.toml names the project ehas, wherever it is
    clone = tmp_path / "clone"
    clone.mkdir()
    (clone / "pyproject.toml").write_text('[project]\nname = "ehas"\n')
    assert "root of the repository" in _refused(capsys, str(clone), "--force")


@pytest.mark.skipif(shutil.which("git") is None, reason="needs git")
def test_the_current_git_top_level_is_refused(capsys, monkeypatch, tmp_path) -> None:
    repo = tmp_path / "work"
    repo.mkdir()
    subprocess.run(["git", "init", "-q", str(repo)], check=True, timeout=60)
    (repo / "README.md").write_text("mine\n")
    monkeypatch.chdir(repo)
    assert "root of the repository" in _refused(capsys, str(repo), "--force")
    assert (repo / "README.md").read_text() == "mine\n"


def test_a_non_empty_folder_needs_force(capsys, tmp_path) -> None:
    out = tmp_path / "mine"
    out.mkdir()
    (out / "README.md").write_text("my notes\n")
    (out / "Makefile").write_text("all:\n")
    assert "non-empty folder" in _refused(capsys, str(out))
    assert (out / "README.md").read_text() == "my notes\n"
    code, err = _codegen(capsys, str(out), "--force")
    assert code == 0, err
    assert "ehas_skyhook_ideal" in (out / "README.md").read_text()
    # a folder the export created is re-exported into without --force
    code, err = _codegen(capsys, str(out))
    assert code == 0 and (out / MARKER).is_file(), err


def test_symlinks_are_never_followed(capsys, tmp_path) -> None:
    victim = tmp_path / "victim.txt"
    victim.write_text("outside\n")
    real = tmp_path / "real"
    real.mkdir()
    link_dir = tmp_path / "link"
    link_dir.symlink_to(real, target_is_directory=True)
    assert "symbolic link" in _refused(capsys, str(link_dir), "--force")
    assert list(real.iterdir()) == []
    out = tmp_path / "out"
    out.mkdir()
    (out / "README.md").symlink_to(victim)
    assert "symbolic link" in _refused(capsys, str(out), "--force")
    assert victim.read_text() == "outside\n"


def test_a_file_as_out_is_refused(capsys, tmp_path) -> None:
    f = tmp_path / "file"
    f.write_text("x")
    assert "is a file" in _refused(capsys, str(f), "--force")


def test_export_c_refuses_a_link_created_after_the_folder_check(tmp_path) -> None:
    x = ca.SX.sym("x", 2)
    law = ca.Function("f", [x], [2 * x])
    out = tmp_path / "out"
    cg.export_c(law, out)
    victim = tmp_path / "victim.txt"
    victim.write_text("outside\n")
    (out / "f.c").unlink()
    (out / "f.c").symlink_to(victim)  # a link planted inside a folder ehas created
    with pytest.raises(ParameterError, match="symbolic link"):
        cg.export_c(law, out)
    assert victim.read_text() == "outside\n"
    with pytest.raises(ParameterError, match="out_dir = ''"):
        cg.export_c(law, "")


def test_files_are_replaced_atomically(tmp_path, monkeypatch) -> None:
    write_file(tmp_path, "a.txt", "old\n")

    def full_disk(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", full_disk)
    with pytest.raises(ParameterError, match="No space left"):
        write_file(tmp_path, "a.txt", "new\n")
    monkeypatch.undo()
    assert (tmp_path / "a.txt").read_text() == "old\n"  # the old file is intact
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]  # no temp file left
