"""Fuzzing every boundary where a user's input comes in, with hypothesis: skill files,
scenario YAML, demonstration files (.npz, CSV, robomimic .h5) and CLI option values.

Each input is either accepted (and then answers) or refused with one NCDSError line (the
CLI: exit 1, or 2 for argparse, one stderr line, no traceback); nothing is written and
nothing overwritten. The example counts are kept modest so that the file runs in about a
minute, and at that scale they are the same on every run; NCDS_FUZZ_SCALE=20 draws twenty
times as many fresh ones (how the faults fixed at the boundaries were found).
"""

import contextlib
import io
import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import SKILLS
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from ncds_drake.cli import main
from ncds_drake.data import load_demonstrations, write_demonstrations
from ncds_drake.errors import NCDSError, SkillFileError
from ncds_drake.safety.field import SafetyField
from ncds_drake.safety.riemann import GaussianObstacle
from ncds_drake.skills import ModulatedSkill, load_skill
from ncds_drake.skills.base import SKILL_VERSION, read_skill_file

SCALE = int(os.environ.get("NCDS_FUZZ_SCALE", "1"))


def fuzz(examples: int):
    """hypothesis settings: ``examples`` × SCALE examples, no deadline (a busy machine), no
    example database (nothing written into the repository). At the default scale the
    examples are the same on every run (``derandomize``), so the suite is a fixed gate; a
    larger NCDS_FUZZ_SCALE draws fresh ones, to look for new faults."""
    return settings(max_examples=examples * SCALE, deadline=None, database=None, derandomize=SCALE == 1,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                           HealthCheck.data_too_large])


def fresh(tmp_path) -> Path:
    """A new folder for one example (hypothesis runs every example in one ``tmp_path``)."""
    return Path(tempfile.mkdtemp(dir=tmp_path))


def one_line(exc: Exception) -> str:
    text = str(exc)
    assert text and "\n" not in text, f"not one line: {text!r}"
    return text


def refused_or_answers(load, path) -> None:
    """``load(path)`` refuses with one NCDSError line, or what it made answers a query."""
    try:
        made = load(path)
    except NCDSError as exc:
        one_line(exc)
        return
    answer(made)


# ---------------------------------------------------------------------------- skill files
def answer(skill) -> None:
    """A loaded skill answers velocity and a short rollout at a demonstration's start, or
    refuses with one NCDSError line (e.g. weights that give a non-finite velocity)."""
    one = skill.bind(skill.condition_of(0)) if skill.is_conditional and skill.kind != "modulated" else skill
    x = one.dataset.positions[0][0]
    try:
        one.velocity(x)
        one.rollout(x, 3)
    except NCDSError as exc:
        one_line(exc)


@pytest.fixture(scope="module")
def skill_files(tmp_path_factory, line_skill_file):
    """name → (path, bytes, dictionary): a skill file of every kind (plain NCDS and metric,
    latent, conditional, modulated)."""
    folder = tmp_path_factory.mktemp("fuzz-skills")
    pose = load_skill(SKILLS / "pose.skill")
    demo = pose.dataset.positions[0]
    modulated = ModulatedSkill(SafetyField(pose, [GaussianObstacle(tuple(demo[len(demo) // 2, :3]), 0.02)]))
    paths = {"ncds": line_skill_file, "metric": SKILLS / "angle.skill", "latent": SKILLS / "pose.skill",
             "conditional": SKILLS / "lasa_shape.skill", "modulated": modulated.save(folder / "modulated.skill")}
    return {name: (p, p.read_bytes(), read_skill_file(p)) for name, p in paths.items()}


def write_skill_dict(folder: Path, d: dict) -> Path:
    path = folder / "mutated.skill"
    with open(path, "wb") as f:
        torch.save(d, f)
    return path


def places(d, where=()):
    """Every (path, value) inside a skill file's dictionary, containers included."""
    items = d.items() if isinstance(d, dict) else enumerate(d) if isinstance(d, list) else ()
    for key, value in items:
        yield where + (key,), value
        yield from places(value, where + (key,))


def replaced(d, where, value):
    """A copy of ``d`` with the entry at ``where`` replaced by ``value`` (DELETE: removed)."""
    if not where:
        return value
    copy = dict(d) if isinstance(d, dict) else list(d)
    if len(where) == 1 and value is DELETE:
        del copy[where[0]]
    else:
        copy[where[0]] = replaced(d[where[0]], where[1:], value)
    return copy


DELETE = object()
KINDS = ["ncds", "metric", "latent", "conditional", "modulated"]


@fuzz(40)
@given(data=st.binary(max_size=4096), keep=st.integers(0, 512))
def test_random_bytes_are_refused(tmp_path, skill_files, data, keep):
    """Random bytes, alone or after the first ``keep`` bytes of a real file (its zip header)."""
    tmp_path = fresh(tmp_path)
    path = tmp_path / "random.skill"
    path.write_bytes(skill_files["ncds"][1][:keep] + data)
    with pytest.raises(SkillFileError) as refused:
        load_skill(path)
    assert str(path) in one_line(refused.value)


@pytest.mark.parametrize("kind", KINDS)
def test_a_truncation_at_every_length_class_is_refused(tmp_path, skill_files, kind):
    """Cut at 0, 1, 2, 4, … bytes (every power of two below the size), in the middle, and
    one byte short."""
    path, content, _ = skill_files[kind]
    lengths = sorted({0, len(content) // 2, len(content) - 1} | {2 ** k for k in range(len(content).bit_length())})
    cut = tmp_path / path.name
    for n in lengths:
        cut.write_bytes(content[:n])
        with pytest.raises(SkillFileError, match="not a readable skill file") as refused:
            load_skill(cut)
        one_line(refused.value)


def tensor_places(d):
    return [where for where, value in places(d) if isinstance(value, torch.Tensor)]


@fuzz(60)
@given(data=st.data())
def test_a_tensor_of_another_shape_or_dtype_or_not_finite_is_refused(tmp_path, skill_files, data):
    tmp_path = fresh(tmp_path)
    kind = data.draw(st.sampled_from(KINDS))
    _, _, d = skill_files[kind]
    where = data.draw(st.sampled_from(tensor_places(d)))
    tensor = d
    for key in where:
        tensor = tensor[key]
    change = data.draw(st.sampled_from(["shape", "dtype", "nan"] if tensor.is_floating_point() and tensor.numel()
                                       else ["shape", "dtype"]))
    if change == "shape":
        shape = data.draw(st.lists(st.integers(0, 4), max_size=3).filter(lambda s: tuple(s) != tuple(tensor.shape)))
        replaced_value = torch.zeros(shape, dtype=tensor.dtype)
    elif change == "dtype":
        dtype = data.draw(st.sampled_from([torch.float16, torch.float32, torch.float64, torch.int32, torch.int64,
                                           torch.uint8, torch.bool, torch.complex64]).filter(lambda t: t != tensor.dtype))
        replaced_value = tensor.to(dtype)
    else:
        replaced_value = tensor.clone()
        replaced_value.view(-1)[data.draw(st.integers(0, tensor.numel() - 1))] = data.draw(
            st.sampled_from([math.nan, math.inf, -math.inf]))
    path = write_skill_dict(tmp_path, replaced(d, where, replaced_value))
    with pytest.raises(SkillFileError) as refused:
        load_skill(path)
    assert str(path) in one_line(refused.value)


values = st.recursive(st.one_of(st.none(), st.booleans(), st.integers(-2 ** 70, 2 ** 70), st.floats(), st.text(max_size=8),
                                st.builds(torch.zeros, st.integers(0, 3))),
                      lambda inner: st.one_of(st.lists(inner, max_size=3), st.dictionaries(st.text(max_size=5), inner,
                                                                                           max_size=3)),
                      max_leaves=4)


@fuzz(60)
@given(data=st.data())
def test_a_missing_key_or_a_wrong_value_is_refused_or_harmless(tmp_path, skill_files, data):
    tmp_path = fresh(tmp_path)
    kind = data.draw(st.sampled_from(KINDS))
    _, _, d = skill_files[kind]
    where, _ = data.draw(st.sampled_from(list(places(d))))
    path = write_skill_dict(tmp_path, replaced(d, where, data.draw(st.one_of(st.just(DELETE), values))))
    refused_or_answers(load_skill, path)


@fuzz(30)
@given(version=st.one_of(st.integers(-2 ** 63, 2 ** 63), st.floats(), st.text(max_size=4), st.none(), st.booleans(),
                         st.just(DELETE)))
def test_a_skill_file_of_another_format_version_is_refused(tmp_path, skill_files, version):
    tmp_path = fresh(tmp_path)
    path = write_skill_dict(tmp_path, replaced(skill_files["ncds"][2], ("version",), version))
    if type(version) is int and version == SKILL_VERSION:
        assert load_skill(path).dim == 2
        return
    with pytest.raises(SkillFileError) as refused:
        load_skill(path)
    message = one_line(refused.value)
    if type(version) is int and version > SKILL_VERSION:     # names both versions
        assert f"version {version} is newer than this ncds-drake reads ({SKILL_VERSION})" in message


@pytest.mark.parametrize("key, value, match", [
    ("format", "ncds-drake-skil", "not an ncds-drake skill file"), ("format", DELETE, "not an ncds-drake skill file"),
    ("format", ["ncds-drake-skill"], "not an ncds-drake skill file"), ("kind", "plane", "unknown skill kind 'plane'"),
    ("kind", ["plain"], "is not a name"), ("version", SKILL_VERSION + 1, f"newer than this ncds-drake reads ({SKILL_VERSION})"),
])
def test_a_wrong_header_is_refused(tmp_path, skill_files, key, value, match):
    path = write_skill_dict(tmp_path, replaced(skill_files["ncds"][2], (key,), value))
    with pytest.raises(SkillFileError, match=match.replace("(", r"\(").replace(")", r"\)")) as refused:
        load_skill(path)
    one_line(refused.value)


# ---------------------------------------------------------------------------- scenario YAML
def yaml_value(v) -> str:
    """A YAML flow value (a tagged mapping as ("Tag", {...}))."""
    if isinstance(v, bool) or v is None:
        return {True: "true", False: "false", None: "null"}[v]
    if isinstance(v, float):
        return ".nan" if math.isnan(v) else (".inf" if v > 0 else "-.inf") if math.isinf(v) else repr(v)
    if isinstance(v, (int, str)):
        return json.dumps(v)
    if isinstance(v, tuple):
        return f"!{v[0]} {yaml_value(v[1])}"
    if isinstance(v, list):
        return "[" + ", ".join(yaml_value(x) for x in v) + "]"
    return "{" + ", ".join(f"{json.dumps(k)}: {yaml_value(x)}" for k, x in v.items()) + "}"


number = st.one_of(st.floats(), st.floats(-2.0, 2.0), st.integers(-10 ** 6, 10 ** 6))
vector = st.lists(st.one_of(st.floats(-1.0, 1.0), st.floats()), max_size=5)
SCENARIO_FIELDS = {  # field → values of its type (out-of-range ones included)
    "duration": number, "time_step": number, "field_rate": number, "latent_field_rate": number,
    "start_demo": st.integers(-10, 10 ** 9), "start_offset": vector, "push.force": vector, "push.start": number,
    "push.duration": number, "push.body": st.sampled_from(["panda_hand", "panda_link3", "nope", ""]),
    "space.width": number, "space.centre": vector, "space.yaw": number, "space.height": number,
    "space.reactivity": number, "space.fit": st.booleans(), "obstacle.radius": number, "obstacle.height": number,
    "obstacle.xy": vector, "obstacle.on_demo": number, "obstacle.margin": number, "obstacle.centre": vector,
    "obstacle.weight": number, "obstacle.schedule": st.lists(vector, max_size=3), "space.velocity_gain": number}
SPACES = {"Planar": {"obstacles": [{"radius": 0.015, "height": 0.04, "on_demo": 0.5}]},
          "Pose": {"obstacles": [{"radius": 0.03, "on_demo": 0.5}]}, "Joint": {}}
SPACE_SKILLS = {"Planar": "angle", "Pose": "pose", "Joint": "panda_v"}
OWN_FIELDS = {"Planar": {"width", "centre", "yaw", "height", "reactivity", "fit", "radius", "height", "xy", "on_demo",
                         "margin"},
              "Pose": {"centre", "tangential", "radius", "weight", "on_demo", "schedule"}, "Joint": {"velocity_gain"}}
anything = st.recursive(st.one_of(st.none(), st.booleans(), st.integers(), st.floats(), st.text(max_size=6)),
                        lambda inner: st.one_of(st.lists(inner, max_size=3),
                                                st.dictionaries(st.text(max_size=6), inner, max_size=2)), max_leaves=5)


@pytest.fixture(scope="module")
def space_skills():
    return {space: load_skill(SKILLS / f"{name}.skill") for space, name in SPACE_SKILLS.items()}


@fuzz(40)
@given(data=st.data())
def test_a_scenario_file_is_refused_in_one_line_or_builds(tmp_path, space_skills, data):
    """A scenario of each space with fields set to values of their type (out of range
    too), to values of any type, or unknown keys: load_scenario and build_station (where
    the numbers meet the skill) refuse it with one line, or the station builds."""
    tmp_path = fresh(tmp_path)
    from ncds_drake.systems.stations.scenario import load_scenario
    from ncds_drake.systems.stations.station import build_station

    tag = data.draw(st.sampled_from(sorted(SPACES)))
    scenario = {"name": "fuzzed", "duration": 1.0, "push": {"force": [10.0, 0.0, 0.0], "start": 0.5, "duration": 0.1}}
    space = json.loads(json.dumps(SPACES[tag]))
    fields = [f for f in SCENARIO_FIELDS if "." not in f or f.split(".")[0] == "push" or f.split(".")[1] in OWN_FIELDS[tag]]
    for _ in range(data.draw(st.integers(1, 3))):
        how = data.draw(st.sampled_from(["typed", "typed", "any", "unknown"]))
        field = data.draw(st.sampled_from(fields))
        value = data.draw(SCENARIO_FIELDS[field] if how == "typed" else anything)
        head, _, key = field.rpartition(".")
        if how == "unknown":
            key = data.draw(st.sampled_from(["colour", "durations", "Duration", "space_"]))
        target = {"": scenario, "push": scenario["push"], "space": space}.get(head)
        if head == "obstacle":
            if not space.get("obstacles"):
                continue
            target = space["obstacles"][0]
        target[key] = value
    scenario["space"] = (tag, space)
    path = tmp_path / "fuzzed.yaml"
    path.write_text("".join(f"{k}: {yaml_value(v)}\n" for k, v in scenario.items()))
    try:
        build_station(load_scenario(path), space_skills[tag])
    except NCDSError as exc:
        one_line(exc)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fuzzed.yaml"]


# ---------------------------------------------------------------------------- demonstration files
def quiet(_line):
    pass


T = np.linspace(0.0, 2.0, 41)
S = 3 * (T / 2) ** 2 - 2 * (T / 2) ** 3
DEMOS = [np.outer(1 - S, a) + 0.3 * np.outer(np.sin(np.pi * S), [-a[1], a[0]]) for a in ([1, .5], [.8, -.4], [-.6, .9])]
arrays = st.one_of(
    hnp.arrays(st.sampled_from([np.float64, np.float32, np.float16, np.int64, np.int8, np.uint8, np.bool_,
                                np.complex128, "U3", "S2"]),
               hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=5)),
    st.sampled_from([np.zeros((0, 2)), np.full((41, 2), np.nan), np.full((41, 2), 1e308), np.zeros((41, 0)),
                     np.linspace(1.0, 0.0, 41)]))
load_options = st.fixed_dictionaries({}, optional={
    "rate": st.one_of(st.floats(), st.floats(1.0, 200.0)), "columns": st.sampled_from(["", "x", "y,x", "x,x", "z"]),
    "smooth": st.integers(-3, 60), "rotation_columns": st.sampled_from(["x", "x,y,x", "a,b,c"]),
    "still_speed": st.floats(), "end_speed": st.floats(), "align_tolerance": st.floats(), "drop_first": st.integers(-3, 60),
    "quaternion_columns": st.sampled_from(["x,y,x,y", "a,b,c,d"]), "quaternion_order": st.sampled_from(["wxyz", "zyx"])})


def check_demo_file(path, options) -> None:
    """``load_demonstrations`` makes a Dataset or refuses in one line, and writes nothing."""
    before = sorted(p.name for p in Path(path).parent.iterdir())
    with np.errstate(all="ignore"):
        try:
            dataset = load_demonstrations(path, log=quiet, **options)
        except NCDSError as exc:
            one_line(exc)
        else:
            assert all(np.all(np.isfinite(p)) for p in dataset.positions + dataset.velocities)
    assert sorted(p.name for p in Path(path).parent.iterdir()) == before


@fuzz(60)
@given(data=st.data())
def test_a_mutated_npz_file_is_refused_in_one_line_or_loads(tmp_path, data):
    tmp_path = fresh(tmp_path)
    path = write_demonstrations(tmp_path / "valid.npz", DEMOS, [T] * 3, columns=["x", "y"], units="m")
    with np.load(path) as npz:
        content = {key: npz[key] for key in npz.files}
    for _ in range(data.draw(st.integers(1, 3))):
        key = data.draw(st.sampled_from(sorted(content) + ["dt", "t_7", "v_0", "demo_3", "demo_01", "t0", "junk"]))
        if data.draw(st.booleans()):
            content.pop(key, None)
        else:
            content[key] = data.draw(arrays)
    mutated = tmp_path / "mutated.npz"
    np.savez(mutated, **content)
    check_demo_file(mutated, data.draw(load_options))


@fuzz(40)
@given(content=st.binary(max_size=3000), suffix=st.sampled_from([".npz", ".csv", ".h5", ".hdf5"]), keep=st.integers(0, 600))
def test_random_bytes_as_a_demonstration_file_are_refused(tmp_path, content, suffix, keep):
    """Random bytes, alone or after the start of a valid file of that layout."""
    tmp_path = fresh(tmp_path)
    valid = {".npz": lambda p: write_demonstrations(p, DEMOS, [T] * 3), ".csv": lambda p: p.write_text(csv_text(0)),
             ".h5": lambda p: write_h5(p, {}), ".hdf5": lambda p: write_h5(p, {})}
    start = tmp_path / f"valid{suffix}"
    valid[suffix](start)
    path = tmp_path / f"random{suffix}"
    path.write_bytes(start.read_bytes()[:keep] + content)
    check_demo_file(path, {"rate": 20.0})


def csv_text(k: int) -> str:
    return "t,x,y,v_x,v_y\n" + "".join(f"{t!r},{x!r},{y!r},0.5,-0.5\n" for t, (x, y) in zip(T, DEMOS[k]))


@fuzz(40)
@given(data=st.data())
def test_a_mutated_csv_folder_is_refused_in_one_line_or_loads(tmp_path, data):
    tmp_path = fresh(tmp_path)
    lines = csv_text(0).splitlines()
    for _ in range(data.draw(st.integers(1, 3))):
        i = data.draw(st.integers(0, len(lines) - 1))
        how = data.draw(st.sampled_from(["line", "field", "delete", "repeat"]))
        if how == "line":
            lines[i] = data.draw(st.text(max_size=20))
        elif how == "field":
            fields = lines[i].split(",")
            fields[data.draw(st.integers(0, len(fields) - 1))] = data.draw(st.one_of(
                st.text(max_size=6), st.sampled_from(["nan", "inf", "1e400", "-0", "", " 1", "0x1", "1_0"])))
            lines[i] = ",".join(fields)
        elif how == "delete" and len(lines) > 1:
            del lines[i]
        else:
            lines.insert(i, lines[i])
    folder = tmp_path / "demos"
    folder.mkdir()
    (folder / "a.csv").write_text("\n".join(lines), encoding="utf-8", errors="surrogateescape")
    (folder / "b.csv").write_text(csv_text(1))
    check_demo_file(folder, data.draw(load_options))


def write_h5(path, changes: dict) -> Path:
    """A robomimic-layout file of DEMOS (obs/eef, a dt attribute), then ``changes``: a
    dataset path → array (None: deleted), an 'ATTR@group' → attribute value."""
    import h5py
    with h5py.File(path, "w") as f:
        for k, x in enumerate(DEMOS):
            f.create_dataset(f"data/demo_{k}/obs/eef", data=x)
            f[f"data/demo_{k}"].attrs["dt"] = 0.05
        for name, value in changes.items():
            if "@" in name:
                attr, group = name.split("@")
                if not isinstance(f.get(group), h5py.Dataset):       # a group an earlier change replaced: no attribute
                    f.require_group(group).attrs[attr] = value
                continue
            if name in f:
                del f[name]
            if value is not None and not any(isinstance(f.get(str(p)), h5py.Dataset) for p in Path(name).parents):
                f.create_dataset(name, data=value)
    return Path(path)


@fuzz(40)
@given(data=st.data())
def test_a_mutated_h5_file_is_refused_in_one_line_or_loads(tmp_path, data):
    tmp_path = fresh(tmp_path)
    changes = {}
    for _ in range(data.draw(st.integers(1, 3))):
        k = data.draw(st.integers(0, 3))
        name = data.draw(st.sampled_from([f"data/demo_{k}/obs/eef", f"data/demo_{k}/t", f"data/demo_{k}/v/eef",
                                          f"data/demo_{k}/obs/more", f"data/demo_{k}/obs", f"data/demo_{k}",
                                          f"dt@data/demo_{k}", "dt@data", "units@data"]))
        value = data.draw(arrays)
        if value.dtype.kind == "U":   # h5py stores bytes, not numpy's unicode strings
            value = np.char.encode(value, "utf-8")
        changes[name] = None if data.draw(st.integers(0, 4)) == 0 and "@" not in name else value
    path = write_h5(tmp_path / "demos.h5", changes)
    check_demo_file(path, {"obs": data.draw(st.sampled_from([None, "eef", "eef,eef", "nope", "more"]))})


# ---------------------------------------------------------------------------- CLI option values
option_values = st.one_of(
    st.integers(-10 ** 12, 10 ** 12).map(str), st.floats().map(repr), st.text(max_size=8),
    st.sampled_from(["", "-1", "0", "1", "nan", "inf", "-inf", "1e400", "0x10", "--x", "1,2", "8,0", "3.5", " 2",
                     "1e-320", "lasa:", "file:", "a.skill"]))
TINY = {"--hidden": "8", "--epochs": "2", "--subsample": "20", "--max-time": "2", "--vae-epochs": "2"}
COMMANDS = {   # command → (its fixed arguments, the options fuzzed)
    "train": (["train", "--data", "lasa:Line", "--quiet"],
              ["--data", "--out", "--hidden", "--activation", "--epsilon", "--model", "--reg", "--beta", "--spread-cap",
               "--epsilon-floor", "--jacobian", "--anchor", "--integrator", "--nodes", "--epochs", "--batch-size", "--lr",
               "--seed", "--patience", "--max-time", "--subsample", "--funnel", "--funnel-rate", "--drop-first",
               "--device", "--latent-dim", "--transition-rate", "--rate", "--columns", "--smooth", "--units"]),
    "train-conditional": (["train-conditional", "--data", "lasa-cond:shape", "--anchor", "pinned", "--quiet"],
                          ["--data", "--condition", "--equilibrium", "--embedding", "--holdout", "--latent-dim",
                           "--ce-weight", "--head-hidden", "--backbone", "--epochs", "--nodes"]),
    "evaluate": (["evaluate", "{skill}", "--curves", "3", "--steps", "10"], ["--json", "--task", "--curves", "--steps"]),
    "certify": (["certify", "{skill}", "--grid", "4", "--samples", "5"],
                ["--json", "--task", "--grid", "--samples", "--enlarge", "--seed"]),
    "plot": (["plot", "{skill}", "--out", "plots"], ["--task"]),     # (a plot that is accepted takes long)
    "simulate": (["simulate", "--skill", "{skill}", "--duration", "0.02"],
                 ["--scenario", "--duration", "--position", "--seed", "--hold", "--html", "--json", "--drop"]),
    "variance": (["variance", str(SKILLS / "pose.skill"), "--out", "v.skill"], ["--centres", "--bandwidth", "--out"]),
    "experiment": (["experiment", "{name}"], ["--seeds", "--backend", "--workers", "--out"]),
}   # (record is left out: what it accepts starts an interactive session; tests/test_record.py has its errors)


@pytest.fixture(scope="module")
def cli_skill(tmp_path_factory):
    path = tmp_path_factory.mktemp("fuzz-cli") / "line.skill"
    assert main(["train", "--data", "lasa:Line", "--model", "ncds", "--out", str(path), "--quiet",
                 *[x for item in TINY.items() for x in item if item[0] != "--vae-epochs"]]) == 0
    return path


def runs_long(duration: str) -> bool:
    try:
        return float(duration) > 1.0
    except ValueError:
        return False


def run_cli(argv) -> tuple[object, str]:
    """(exit code, stderr) of ``main(argv)`` in this process."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main(argv)
        except SystemExit as exc:       # argparse: --help (0) or a usage error (2)
            code = exc.code
    return code, err.getvalue()


@fuzz(40)
@given(data=st.data())
def test_random_option_values_give_one_line_or_run(tmp_path, monkeypatch, cli_skill, data):
    """One or two options of a command get random values (the others small, so that what
    is accepted runs in seconds): exit 0, or 1 or 2 with one stderr line; a refused run
    writes nothing."""
    tmp_path = fresh(tmp_path)
    monkeypatch.chdir(tmp_path)
    command = data.draw(st.sampled_from(sorted(COMMANDS)))
    fixed, options = COMMANDS[command]
    fuzzed = {o: data.draw(option_values) for o in data.draw(st.lists(st.sampled_from(options), min_size=1,
                                                                      max_size=2, unique=True))}
    argv = [a.replace("{skill}", str(cli_skill)).replace("{name}", data.draw(option_values.filter(
        lambda v: not v.startswith("-")))) for a in fixed]
    if command in ("train", "train-conditional"):
        argv += ["--out", "out.skill"] + [x for o, v in TINY.items() if o not in fuzzed for x in (o, v)]
    for option, value in fuzzed.items():
        argv.append(f"{option}={value}")
    # A long simulation that is accepted would only take long.
    assume(not (command == "simulate" and "--duration" in fuzzed and runs_long(fuzzed["--duration"])))
    code, err = run_cli(argv)
    assert code in (0, 1, 2), (argv, code, err)
    if code:
        assert err.count("\n") == 1 and "Traceback" not in err, (argv, err)
        assert sorted(p.name for p in tmp_path.iterdir()) == [], argv
