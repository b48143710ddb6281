"""A training run's output folder: written beside its destination and moved into place only when complete.

A run never destroys what it replaces. It writes into a hidden folder in the
destination's parent, `.<name>.<random>.partial` (the same filesystem, so the
final move is a rename), and an existing run there is replaced only once the new
one is complete: renamed aside, the new folder renamed into its place, and only
then removed. A run that fails or is stopped leaves the destination as it was and
keeps its partial folder, log.csv included, to show how far it got.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from dualarm_sim.errors import DualarmError


@contextmanager
def run_folder(dest: Path, replace: bool = False) -> Iterator[Path]:
    """Yield a fresh folder to write a run into; when the block completes, it becomes `dest`.

    A non-empty `dest` is refused at once (DualarmError) unless `replace`. If the block raises,
    `dest` is untouched and the partial folder's path is written to stderr."""
    dest = Path(dest)
    _check_free(dest, replace)
    dest.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", suffix=".partial", dir=dest.parent))
    try:
        yield work
    except BaseException:
        print(f"dualarm: {dest} is untouched; the partial run is in {work}", file=sys.stderr)
        raise
    try:
        _check_free(dest, replace)  # something may have been written there while the run went on
    except DualarmError as exc:
        raise DualarmError(f"{exc}; this run is in {work}") from None
    if dest.is_dir() and any(dest.iterdir()):
        old = work.with_suffix(".old")
        os.rename(dest, old)
        try:
            os.rename(work, dest)
        except BaseException:
            os.rename(old, dest)
            raise
        shutil.rmtree(old)
    else:
        os.replace(work, dest)  # onto nothing or an empty folder: one atomic rename


def _check_free(dest: Path, replace: bool) -> None:
    if dest.exists() and not dest.is_dir():
        raise DualarmError(f"--out {dest}: a file, not a folder")
    if not replace and dest.is_dir() and any(dest.iterdir()):
        raise DualarmError(
            f"--out {dest}: holds files already (an earlier run?); add --force to replace it "
            f"once the new run is complete"
        )
