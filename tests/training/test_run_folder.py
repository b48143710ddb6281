"""A training run's folder: written beside its destination, moved into place only when complete."""

import pytest

from dualarm_sim.errors import DualarmError
from training.run_folder import run_folder


def contents(folder):
    return {p.relative_to(folder): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


@pytest.fixture
def old_run(tmp_path):
    dest = tmp_path / "run"
    dest.mkdir()
    (dest / "policy.pt").write_bytes(b"old weights")
    (dest / "log.csv").write_text("step,stage\n10000,train\n")
    return dest


def test_a_folder_that_holds_files_is_refused_before_anything_is_written(old_run):
    before = contents(old_run.parent)
    with pytest.raises(DualarmError, match="--force"):
        with run_folder(old_run):
            pytest.fail("the run must not start")
    assert contents(old_run.parent) == before and sorted(old_run.parent.iterdir()) == [old_run]


def test_with_replace_the_old_run_stays_until_the_new_one_is_complete(old_run):
    before = contents(old_run)
    with run_folder(old_run, replace=True) as work:
        (work / "policy.pt").write_bytes(b"new weights")
        assert work.parent == old_run.parent and contents(old_run) == before
    assert contents(old_run) == {(old_run / "policy.pt").relative_to(old_run): b"new weights"}
    assert sorted(old_run.parent.iterdir()) == [old_run]  # the old run is removed, no folder left behind


def test_a_failed_run_leaves_the_destination_untouched_and_says_where_its_partial_folder_is(old_run, capsys):
    before = contents(old_run)
    with pytest.raises(RuntimeError):
        with run_folder(old_run, replace=True) as work:
            (work / "log.csv").write_text("step,stage\n")
            raise RuntimeError("stopped midway")
    assert contents(old_run) == before
    assert (work / "log.csv").is_file() and str(work) in capsys.readouterr().err


def test_a_new_or_empty_destination_is_filled_without_replace(tmp_path):
    (tmp_path / "empty").mkdir()
    for dest in (tmp_path / "empty", tmp_path / "new" / "run"):
        with run_folder(dest) as work:
            (work / "log.csv").write_text("step\n")
        assert contents(dest) == {(dest / "log.csv").relative_to(dest): b"step\n"}
