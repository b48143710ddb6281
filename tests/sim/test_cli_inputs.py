"""Every wrong input a user can give `dualarm` is one line on stderr and exit code 2, never a traceback.

The spec below says what each option of each subcommand takes; hypothesis draws values outside it,
and broken files of every kind the CLI reads. The run is in-process (`main(argv)`), so a value the
CLI wrongly accepts starts real work and shows up as a wrong exit code or an exception here.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import re
import shutil
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dualarm_sim.cli import build_parser, main
from dualarm_sim.config import ASSETS_DIR, DEFAULT_CELL_PATH

MAX_EPISODES = 1_000_000
SEED_MAX = 2**32 - 1

# option -> kind; (command, option) -> kind where one command's option means something else.
SPEC = {
    "--episodes": ("count", 1, MAX_EPISODES),
    "--eval-episodes": ("count", 1, MAX_EPISODES),
    "--physics-moves": ("count", 1, MAX_EPISODES),
    "--physics-episodes": ("count", 1, MAX_EPISODES),
    "--compare-episodes": ("count", 1, MAX_EPISODES),
    "--vision-poses": ("count", 1, MAX_EPISODES),
    "--moves": ("count", 1, MAX_EPISODES),
    "--seed": ("count", 0, SEED_MAX),
    "--max-moves": ("count", 1, 7),
    "--marks": ("count", 4, 100),
    "--self-calibrate": ("count", 0, 100),
    "--workers": ("count", 1, 256),
    "--steps": ("count", 1, 10**9),
    "--refine-steps": ("count", 0, 10**9),
    "--poses": ("count", 1, MAX_EPISODES),
    "--frames": ("count", 1, 100_000),
    "--perturb": ("number", 0.0, 1.0),
    "--margin": ("number", 0.0, 180.0),
    "--fps": ("positive", 1000.0),
    "--camera-fps": ("number", 0.0, 100.0),
    "--time-scale": ("positive", 100.0),
    "--values": ("number", -math.inf, math.inf),
    "--start": ("numbers", 3),
    "--goal": ("numbers", 3),
    "--camera-offset": ("numbers", 3),
    "--baud": ("baud",),
    "--record": ("file", ".rrd"),
    "--log": ("file", ".jsonl"),
    "--camera-record": ("file", ".db3"),
    "--out": ("folder",),
    "--config": ("input",),
    "--cell": ("input",),
    "--init": ("input",),
    "--policy": ("input",),
    "--noise": ("input",),
    "--preset": ("input",),
    "--randomize": ("input",),
    "--calibration": ("input",),
    "--camera-calibration": ("input",),
    "--virtual-cell": ("input",),
    "--true-cell": ("input",),
    "--from-log": ("input",),
}
SPEC_BY_COMMAND = {
    ("workspace", "--out"): ("file", ".png", ".pdf", ".svg"),
    ("record", "--out"): ("file", ".rrd"),
    ("fit-noise", "--out"): ("file", ".toml"),
    ("calibrate-camera", "--out"): ("file", ".toml"),
    ("calibrate", "--out"): ("file", ".toml"),
    ("vision-check", "--out"): ("file", ".png", ".pdf", ".svg"),
    ("fit-noise", "--moves"): ("count", 20, MAX_EPISODES),
    ("fit-sensing", "--out"): ("file", ".toml"),
    ("fit-sensing", "--episodes"): ("count", 10, MAX_EPISODES),
    ("markers", "--out"): ("file", ".pdf", ".png", ".svg"),
    ("identify", "--poses"): ("count", 3, 200),
    ("demo", "--identify-poses"): ("count", 3, 200),
}
# Checked when the command opens them (each has its own one-line test): a device, a cluster, a name.
AT_RUN_TIME = {
    "--port": "a serial device (tests/hardware/test_deploy.py)",
    "--camera": "a camera device (tests/hardware/test_deploy.py)",
    "--ray": "a cluster address (dualarm_sim/experiments/cluster.py)",
    "--param": "a randomization parameter (tests/sim/test_cli.py)",
}


def _options() -> list[tuple[str, argparse.Action]]:
    parser = build_parser()
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices
    return [
        (name, action)
        for name, sub in commands.items()
        for action in sub._actions
        if action.option_strings and action.nargs != 0 and action.option_strings[0] != "--help"
    ]


def _kind(command: str, action: argparse.Action):
    if action.choices is not None:
        return ("choice", tuple(action.choices))
    option = action.option_strings[0]
    return SPEC_BY_COMMAND.get((command, option), SPEC.get(option))


OPTIONS = [(c, a.option_strings[0], _kind(c, a)) for c, a in _options() if a.option_strings[0] not in AT_RUN_TIME]


def test_the_spec_covers_every_option_of_every_subcommand():
    unknown = [
        f"{c} {a.option_strings[0]}"
        for c, a in _options()
        if _kind(c, a) is None and a.option_strings[0] not in AT_RUN_TIME
    ]
    assert not unknown, f"say in SPEC what these options take: {unknown}"


@pytest.fixture(scope="module")
def places(tmp_path_factory):
    """An existing file, and existing folders named like files of every kind the CLI writes."""
    root = tmp_path_factory.mktemp("places")
    (root / "file.txt").write_text("not a folder")
    for suffix in (".png", ".pdf", ".svg", ".rrd", ".jsonl", ".toml", ".db3"):
        (root / f"folder{suffix}").mkdir()
    return root


_TEXT = st.text(st.characters(blacklist_categories=("Cc", "Cs")), max_size=8)


def _not(parse):
    def fails(text: str) -> bool:
        try:
            parse(text)
        except (ValueError, OverflowError):
            return True
        return False

    return _TEXT.filter(fails)


def _wrong(kind: tuple, places: Path) -> st.SearchStrategy[str]:
    name = kind[0]
    if name == "count":
        lo, hi = kind[1], kind[2]
        return st.one_of(
            st.integers(max_value=lo - 1).map(str),
            st.integers(min_value=hi + 1).map(str),
            st.floats(allow_nan=False, allow_infinity=False).filter(lambda v: v != int(v)).map(repr),
            _not(int),
        )
    if name in ("number", "positive"):
        lo, hi = (0.0, kind[1]) if name == "positive" else (kind[1], kind[2])
        below = st.floats(max_value=lo, exclude_max=name != "positive", allow_nan=False, allow_infinity=False)
        above = st.floats(min_value=hi, exclude_min=True, allow_nan=False, allow_infinity=False)
        bad = [st.sampled_from(["nan", "inf", "-inf", "NaN"]), _not(float)]
        bad += [below.map(repr)] if math.isfinite(lo) else []
        bad += [above.map(repr)] if math.isfinite(hi) else []
        return st.one_of(*bad)
    if name == "numbers":
        n = kind[1]
        finite = st.floats(allow_nan=False, allow_infinity=False).map(repr)
        return st.one_of(
            st.lists(finite, max_size=6).filter(lambda v: len(v) != n).map(",".join),
            st.lists(finite, min_size=n - 1, max_size=n - 1).map(lambda v: ",".join([*v, "nan"])),
            st.sampled_from(["x,y,z", "", "1,,2"]),
        )
    if name == "baud":
        return st.one_of(st.integers().filter(lambda v: v not in (2400, 9600, 38400, 115200)).map(str), _not(int))
    if name == "file":
        suffixes = kind[1:]
        wrong_suffix = st.sampled_from([".txt", ".jpg", "", ".rrd", ".png", ".toml"]).filter(
            lambda s: s not in suffixes
        )
        return st.one_of(
            wrong_suffix.map(lambda s: str(places / f"out{s}")),
            st.sampled_from(suffixes).map(lambda s: str(places / f"folder{s}")),
            st.sampled_from(suffixes).map(lambda s: str(places / "file.txt" / f"out{s}")),
        )
    if name == "folder":
        return st.sampled_from([str(places / "file.txt"), str(places / "file.txt" / "sub")])
    if name == "input":
        return _TEXT.filter(lambda t: t.strip() and t not in (".", "..")).map(lambda t: f"{places}/no/{t}")
    if name == "choice":
        return _TEXT.filter(lambda t: t not in kind[1])
    raise AssertionError(f"no wrong values for {kind}")


def _run(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:  # main returns its code; this is what a parser that exits itself says
            code = exc.code
    return code, out.getvalue(), err.getvalue()


def _assert_one_line_error(argv: list[str], code: int, out: str, err: str, names: str) -> None:
    assert code == 2, f"{argv}: exit {code}\n{err}"
    assert err.count("\n") == 1 and err.endswith("\n"), f"{argv}: not one line:\n{err}"
    assert names in err, f"{argv}: the error does not name {names!r}: {err}"
    assert out == "" or isinstance(json.loads(out), dict), f"{argv}: stdout {out!r}"


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_a_wrong_value_for_any_option_is_one_line_naming_it(places, data):
    command, option, kind = data.draw(st.sampled_from(OPTIONS))
    value = data.draw(_wrong(kind, places))
    argv = [command, f"{option}={value}"]  # '=' so that a value starting with '-' stays a value
    _assert_one_line_error(argv, *_run(argv), names=option)


# -- broken files -----------------------------------------------------------------------------------

CHECKPOINT = ASSETS_DIR.parent / "checkpoints" / "arch_b"
FILES = {  # kind -> (a valid file, the command that reads it first, with the file at {F} and outputs at {T})
    "cell": (DEFAULT_CELL_PATH, ["workspace", "--config", "{F}", "--out", "{T}/w.png"]),
    "hyperparameter": (
        ASSETS_DIR.parent / "training" / "configs" / "improved_b.toml",
        ["train", "--arch", "b", "--config", "{F}", "--out", "{T}/run", "--eval-episodes", "1"],
    ),
    "noise profile": (
        ASSETS_DIR / "noise" / "wide_fitted.toml",
        ["eval", "--policy", "planner", "--noise", "{F}", "--episodes", "1", "--out", "{T}/e"],
    ),
    "randomization preset": (
        ASSETS_DIR / "randomization" / "wide.toml",
        ["compare", "--policy", "planner", "--preset", "{F}", "--episodes", "1", "--out", "{T}/c"],
    ),
    "servo calibration": (
        ASSETS_DIR.parent / "hardware" / "calibration" / "nominal.toml",
        ["deploy", "--virtual", "--policy", "planner", "--calibration", "{F}", "--log", "{T}/d.jsonl"],
    ),
    "camera calibration": (
        None,
        ["deploy", "--virtual", "--policy", "planner", "--camera-calibration", "{F}", "--log", "{T}/d.jsonl"],
    ),
}
CAMERA_TOML = "[camera]\nposition_mm = [0.0, 0.0, 600.0]\nfovy_deg = 42.0\nrms_px = 0.1\nmarks = 9\n"
_ASSIGNMENT = re.compile(r"^(\s*[A-Za-z_][\w-]*\s*=\s*)(.+)$")


def _wrong_literals(value: str) -> list[str]:
    """TOML values of a type no field of that shape takes (every loader checks types)."""
    value = value.split("#")[0].strip()
    if value.startswith('"'):
        return ["12345", "[1]"]
    if value in ("true", "false"):
        return ['"yes"', "1"]
    if value.startswith("["):
        return ['"x"', "1.5"]
    return ['"x"', "nan", "[1]"]


@st.composite
def broken_toml(draw, text: str, drop_keys: bool) -> str:
    """`text` with one value of the wrong type, one required line gone, or not TOML at all."""
    lines = text.splitlines()
    keyed = [i for i, line in enumerate(lines) if _ASSIGNMENT.match(line)]
    how = draw(st.sampled_from(["type", "garbage"] + (["drop"] if drop_keys else [])))
    if how == "garbage":
        return draw(_TEXT) + "\n= not toml\n"
    i = draw(st.sampled_from(keyed))
    if how == "drop":
        return "\n".join(lines[:i] + lines[i + 1 :]) + "\n"
    head, value = _ASSIGNMENT.match(lines[i]).groups()
    wrong = draw(st.sampled_from(_wrong_literals(value)))
    return "\n".join(lines[:i] + [head + wrong] + lines[i + 1 :]) + "\n"


# Kinds whose every key is required: dropping one is an error too (elsewhere a default fills it in).
ALL_REQUIRED = {"cell"}


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_a_broken_file_of_any_kind_is_one_line_naming_it(tmp_path_factory, data):
    kind = data.draw(st.sampled_from(sorted(FILES)))
    valid, command = FILES[kind]
    text = CAMERA_TOML if valid is None else Path(valid).read_text()
    folder = tmp_path_factory.mktemp("broken")
    path = folder / "broken.toml"
    path.write_text(data.draw(broken_toml(text, kind in ALL_REQUIRED)))
    argv = [a.format(F=path, T=folder) for a in command]
    _assert_one_line_error(argv, *_run(argv), names=str(path))


@st.composite
def broken_metadata(draw, meta: dict) -> dict:
    """policy.json without one of the fields loading relies on, or with it of the wrong type."""
    key = draw(
        st.sampled_from(
            [
                "arch",
                "cell_hash",
                "networks",
                "n_obs",
                "n_actions",
                "hyperparams",
                "hyperparams.hidden",
                "hyperparams.arch",
            ]
        )
    )
    # Only the top-level fields are all required: a hyperparameter left out takes its default.
    wrong = draw(st.sampled_from(["x", 5, -1, [], {}, True] + ([] if "." in key else [None])))
    meta = json.loads(json.dumps(meta))
    table, _, leaf = key.rpartition(".")
    holder = meta[table] if table else meta
    if wrong is None:
        del holder[leaf]
    else:
        holder[leaf] = wrong
    return meta


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_a_checkpoint_with_a_missing_or_mistyped_field_is_one_line_naming_it(tmp_path_factory, data):
    folder = tmp_path_factory.mktemp("checkpoint") / "ckpt"
    shutil.copytree(CHECKPOINT, folder)
    meta = broken_metadata(json.loads((CHECKPOINT / "policy.json").read_text()))
    (folder / "policy.json").write_text(json.dumps(data.draw(meta)))
    argv = ["eval", "--policy", str(folder), "--episodes", "1", "--out", str(folder.parent / "e")]
    _assert_one_line_error(argv, *_run(argv), names=str(folder))
