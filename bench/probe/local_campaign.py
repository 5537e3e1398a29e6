"""The local campaign: malformed job files, CSVs, images, model files and flags through the CLI.

Inputs are made from the examples by mutation (every count and real-valued key of every
example set to a huge, negative, NaN or zero value, ...) and from valid files made here (a
CSV, small models from `vcp run`), each with a one-line description.
"""

import json
import os
import re
import shutil
import struct
import subprocess
import zlib

from probe import Case, Outcome

TIMEOUT_S = 60

# Keys holding a count: zero, negative, huge and NaN are all wrong for them (but for those
# where 0 means "none" or "all", whose zero is left out).
COUNT_KEYS = {
    "episodes", "max_steps", "interactions", "max_episode_steps", "iterations", "backups",
    "trees", "n_trees", "n_min", "k", "selection_episodes", "selection_max_steps",
    "max_keypoints", "view", "view_width", "view_height", "width", "height", "window",
    "distractor_bits", "max_stages", "epsilon_decay_episodes", "fill_below",
}
# 0 means none, all, no refinement or no decay for these.
ZERO_MEANS_SOMETHING = {
    "selection_episodes", "max_keypoints", "distractor_bits", "fill_below", "max_stages",
    "epsilon_decay_episodes",
}
# A huge value is a legal extreme for these: a threshold (`fill_below`: always fill in), a
# minimum leaf size (`n_min`: stumps), all attributes (`k`, clamped like Geurts's K), a decay
# that never ends.
HUGE_IS_LEGAL = {"fill_below", "n_min", "k", "epsilon_decay_episodes"}
# Real-valued keys that must be finite and non-negative (rewards may be negative: only NaN
# and infinity are wrong there).
REAL_KEYS = {
    "discount", "alpha", "epsilon", "epsilon_final", "step", "noise", "slip",
    "contrast_threshold", "colour_weight", "step_size_exponent",
}
REWARD_KEYS = {"goal_reward", "step_reward"}
# Probabilities and discounts: above 1 is wrong too.
AT_MOST_ONE = {"discount", "epsilon", "epsilon_final", "slip"}


def run_cli(vcp, argv, cwd, timeout=TIMEOUT_S):
    """Runs `vcp argv...` and returns its Outcome."""
    try:
        proc = subprocess.run([vcp] + argv, cwd=cwd, capture_output=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return Outcome(refused=True, text="", hung=True, detail=f"(no exit in {timeout} s)")
    text = (proc.stdout + proc.stderr).decode("utf-8", "replace")
    rc = proc.returncode
    panicked = rc < 0 or rc in (101, 134)
    return Outcome(refused=rc != 0, text=text, panicked=panicked,
                   detail=f"(exit {rc})" if rc != 0 else "")


# ---------------------------------------------------------------------------------------------
# Files made here
# ---------------------------------------------------------------------------------------------


def png(width, height, rows=None, colour_type=2):
    """A PNG of `width`×`height` (RGB), its pixel rows `rows` or black; IHDR as declared."""
    def chunk(kind, data):
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    if rows is None:
        row = b"\0" + b"\0" * (width * 3)
        compressor = zlib.compressobj(9)
        data = b"".join(compressor.compress(row) for _ in range(height)) + compressor.flush()
    else:
        data = zlib.compress(rows)
    ihdr = struct.pack(">IIBBBBB", width, height, 8, colour_type, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", data)
            + chunk(b"IEND", b""))


def png_header_only(width, height):
    """A PNG whose IHDR declares `width`×`height` followed by a tiny IDAT: a lying header."""
    return png(width, height, rows=b"\0" * 64)


def write(path, data):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "wb" if isinstance(data, bytes) else "w") as f:
        f.write(data)
    return path


# ---------------------------------------------------------------------------------------------
# Job-file mutation
# ---------------------------------------------------------------------------------------------

KEY_LINE = re.compile(r"^(\s*)([a-z_]+)(\s*=\s*)([-+0-9.][^#\n]*?)(\s*(#.*)?)$")


def numeric_keys(text):
    """(line index, section, key, value) of every `key = number` line of a TOML text."""
    section = ""
    found = []
    for i, line in enumerate(text.split("\n")):
        header = re.match(r"^\s*\[+([^\]]+)\]+", line)
        if header:
            section = header.group(1).strip()
            continue
        m = KEY_LINE.match(line)
        if m:
            found.append((i, section, m.group(2), m.group(4)))
    return found


def with_value(text, line_index, value):
    lines = text.split("\n")
    m = KEY_LINE.match(lines[line_index])
    lines[line_index] = f"{m.group(1)}{m.group(2)}{m.group(3)}{value}"
    return "\n".join(lines)


def mutations(key):
    """The hostile values for `key`: (label, TOML value)."""
    if key in COUNT_KEYS:
        out = [("negative", "-3"), ("NaN", "nan"), ("2^64", "18446744073709551616"),
               ("a string", '"ten"')]
        if key not in HUGE_IS_LEGAL:
            out.append(("huge", "1000000000000000"))
        if key not in ZERO_MEANS_SOMETHING:
            out.append(("zero", "0"))
        return out
    if key in REAL_KEYS:
        out = [("NaN", "nan"), ("infinite", "inf"), ("negative", "-1.0")]
        if key in AT_MOST_ONE:
            out.append(("above 1", "1.5"))
        return out
    if key in REWARD_KEYS:
        return [("NaN", "nan"), ("infinite", "-inf")]
    if key == "seed":
        return [("negative", "-1"), ("2^64", "18446744073709551616"), ("a float", "1.5")]
    return []


def example_mutations(repo, work, vcp):
    """Every (section, key, mutation) of the examples, once, run through `vcp run`."""
    seen = set()
    examples = sorted(f for f in os.listdir(os.path.join(repo, "examples")) if f.endswith(".toml"))
    # The mutated jobs sit in mut/: the files the examples name (examples/data/) go beside them.
    shutil.copytree(os.path.join(repo, "examples", "data"), os.path.join(work, "mut", "data"),
                    dirs_exist_ok=True)
    for name in examples:
        if name == "continuous-navigation.toml":
            continue  # a kind this version refuses: covered by a case of its own
        text = open(os.path.join(repo, "examples", name)).read()
        for line_index, section, key, _value in numeric_keys(text):
            for label, value in mutations(key):
                identity = (section, key, label)
                if identity in seen:
                    continue
                seen.add(identity)
                where = f"[{section}] {key}" if section else key
                path = write(os.path.join(work, "mut", f"{len(seen)}.toml"),
                             with_value(text, line_index, value))
                yield (Case(f"{name}: {where} = {value} ({label})", "refuse", [key]),
                       ["run", path, "-o", os.path.join(work, "out", f"mut-{len(seen)}"), "-q"])


# ---------------------------------------------------------------------------------------------
# The campaign
# ---------------------------------------------------------------------------------------------

# A small Q-learning job whose layout is given by `{layout}`: inline here, a file in the
# cluster campaign.
Q_TEMPLATE = """name = "probe-q"
kind = "q-learning"
seed = 3
[task.gridworld]
{layout}
[q_learning]
episodes = 30
max_steps = 50
[evaluation]
episodes = 5
max_steps = 20
"""

Q_JOB = Q_TEMPLATE.format(layout='layout = """\n#######\n#S...G#\n#######\n"""')

ET_JOB = """name = "probe-et"
kind = "extra-trees"
seed = 11
[data]
csv = "{csv}"
target = "y"
[forest]
n_trees = 4
"""

RLVC_JOB = """name = "probe-rlvc"
kind = "rlvc"
seed = 1
[task.visual-gridworld]
preset = "small"
photo = "{photo}"
view = {view}
[rlvc]
interactions = 300
max_episode_steps = 20
[rlvc.features]
max_keypoints = 30
[evaluation]
episodes = 3
max_steps = 30
"""


def good_csv(rows=120):
    lines = ["a,b,c,y"]
    for i in range(rows):
        a, b, c = (i * 37 % 101) / 101, (i * 53 % 97) / 97, (i * 11 % 89) / 89
        lines.append(f"{a:.4f},{b:.4f},{c:.4f},{a + 2 * b:.4f}")
    return "\n".join(lines) + "\n"


def run(vcp, repo, work, tally):
    os.makedirs(work)
    assets = os.path.join(repo, "assets")
    cases = []
    out_n = [0]

    def out():
        out_n[0] += 1
        return os.path.join(work, "out", f"o{out_n[0]}")

    def add(case, argv, timeout=TIMEOUT_S):
        cases.append((case, argv, timeout))

    # Valid inputs, and the models the model-file cases mutate.
    write(os.path.join(work, "data.csv"), good_csv())
    write(os.path.join(work, "q.toml"), Q_JOB)
    write(os.path.join(work, "et.toml"), ET_JOB.format(csv="data.csv"))
    shutil.copy(os.path.join(assets, "chelsea.png"), os.path.join(work, "photo.png"))
    write(os.path.join(work, "rlvc.toml"), RLVC_JOB.format(photo="photo.png", view=48))
    models = {}
    for name in ("q", "et", "rlvc"):
        models[name] = os.path.join(work, "model-" + name)
        case = Case(f"control: vcp run of a valid {name} job", "accept")
        tally.record(case, run_cli(vcp, ["run", name + ".toml", "-o", models[name], "-q"], work))

    def job(name, text):
        return write(os.path.join(work, "jobs", name), text)

    def q_with(old, new, name):
        assert old in Q_JOB, old
        return job(name, Q_JOB.replace(old, new, 1))

    # --- job files: structure -----------------------------------------------------------------
    structural = [
        ("bad TOML (unclosed string)", 'name = "x\nkind = "q-learning"\n', ["TOML", "line"]),
        ("empty job file", "", ["name", "kind", "missing"]),
        ("binary job file", "\x00\x01\x02\xff\xfe garbage", ["TOML", "line", "UTF-8", "utf"]),
        ("unknown top-level key", Q_JOB + "colour = 3\n", ["colour"]),
        ("unknown key in [q_learning]", Q_JOB.replace("[q_learning]\n", "[q_learning]\nepisodez = 3\n"), ["episodez"]),
        ("unknown section", Q_JOB + "[bogus]\nx = 1\n", ["bogus"]),
        ("unknown task", Q_JOB.replace("[task.gridworld]", "[task.maze]"), ["maze"]),
        ("missing name", Q_JOB.replace('name = "probe-q"\n', ""), ["name"]),
        ("missing kind", Q_JOB.replace('kind = "q-learning"\n', ""), ["kind"]),
        ("unknown kind", Q_JOB.replace('"q-learning"', '"deep-q"'), ["kind", "deep-q"]),
        ("continuous actions for rlvc (the rljc example as kind rlvc)", open(os.path.join(repo, "examples", "continuous-navigation.toml")).read().replace('kind = "rljc"', 'kind = "rlvc"'), ["rljc"]),
        ("name with a slash", Q_JOB.replace('"probe-q"', '"a/b"'), ["name"]),
        ("name climbing out (../../escape)", Q_JOB.replace('"probe-q"', '"../../escape"'), ["name"]),
        ("empty name", Q_JOB.replace('"probe-q"', '""'), ["name"]),
        ("name of 10,000 characters", Q_JOB.replace('"probe-q"', '"' + "n" * 10000 + '"'), ["name"]),
        ("seed as a string", Q_JOB.replace("seed = 3", 'seed = "three"'), ["seed"]),
        ("duplicate key", Q_JOB.replace("seed = 3", "seed = 3\nseed = 4"), ["seed", "duplicate"]),
        ("no task section", Q_JOB.replace("[task.gridworld]", "[other]"), ["task", "other"]),
        ("two task sections", Q_JOB + "[task.binary-gridworld]\n", ["task"]),
        ("[q_learning] as an array of tables", Q_JOB.replace("[q_learning]", "[[q_learning]]"), ["q_learning"]),
        ("episodes as an array", Q_JOB.replace("episodes = 30", "episodes = [30]"), ["episodes"]),
        ("10,000-deep nested array", Q_JOB + "deep = " + "[" * 10000 + "]" * 10000 + "\n", ["deep", "recursion", "nest", "TOML", "depth"]),
        ("10,000-deep inline tables", Q_JOB + "deep = " + "{a = " * 10000 + "1" + "}" * 10000 + "\n", ["deep", "recursion", "nest", "TOML", "depth"]),
        ("episodes x max_steps over the step bound", Q_JOB.replace("episodes = 30", "episodes = 9000000").replace("max_steps = 50", "max_steps = 900000"), ["steps", "limit", "bound"]),
        ("step_size unknown", Q_JOB.replace("max_steps = 50", 'max_steps = 50\nstep_size = "sometimes"'), ["step_size"]),
    ]
    for i, (description, text, keywords) in enumerate(structural):
        add(Case("job: " + description, "refuse", keywords), ["run", job(f"s{i}.toml", text), "-o", out(), "-q"])

    # --- job files: layouts and files they name -----------------------------------------------
    no_goal = Q_JOB.replace("#S...G#", "#S....#")
    layouts = [
        ("layout without a goal", no_goal, ["goal", "G"]),
        ("layout without a start", Q_JOB.replace("#S...G#", "#....G#"), ["start", "S"]),
        ("goal walled off", Q_JOB.replace("#S...G#", "#S..#G#"), ["goal", "reach"]),
        ("layout with an unknown character", Q_JOB.replace("#S...G#", "#S.x.G#"), ["layout", "x"]),
        ("empty layout", Q_JOB.replace("#######\n#S...G#\n#######\n", ""), ["layout"]),
        ("layout of 1001 x 1001 cells", Q_JOB.replace("#######\n#S...G#\n#######\n", "S" + "." * 999 + "G\n" + ("." * 1001 + "\n") * 1000), ["cells", "limit", "layout"]),
        ("layout and layout_file both", Q_JOB.replace("[task.gridworld]", '[task.gridworld]\nlayout_file = "maze.txt"'), ["layout"]),
        ("layout_file missing", Q_JOB.replace('layout = """\n#######\n#S...G#\n#######\n"""', 'layout_file = "nowhere.txt"'), ["nowhere.txt"]),
        ("layout_file = /dev/zero", Q_JOB.replace('layout = """\n#######\n#S...G#\n#######\n"""', 'layout_file = "/dev/zero"'), ["/dev/zero"]),
        ("layout_file = /etc/passwd (absolute, not a layout)", Q_JOB.replace('layout = """\n#######\n#S...G#\n#######\n"""', 'layout_file = "/etc/passwd"'), ["layout", "passwd"]),
        ("layout_file = ../../../../etc/hostname", Q_JOB.replace('layout = """\n#######\n#S...G#\n#######\n"""', 'layout_file = "../../../../../../etc/hostname"'), ["layout", "hostname"]),
        ("layout_file is a directory", Q_JOB.replace('layout = """\n#######\n#S...G#\n#######\n"""', 'layout_file = "."'), ["layout", "directory", "."]),
        ("layout_file binary", Q_JOB.replace('layout = """\n#######\n#S...G#\n#######\n"""', 'layout_file = "binary.bin"'), ["binary.bin", "layout"]),
    ]
    write(os.path.join(work, "jobs", "binary.bin"), bytes(range(256)) * 4)
    write(os.path.join(work, "jobs", "maze.txt"), "#######\n#S...G#\n#######\n")
    for i, (description, text, keywords) in enumerate(layouts):
        add(Case("job: " + description, "refuse", keywords), ["run", job(f"l{i}.toml", text), "-o", out(), "-q"])
    add(Case("control: layout_file relative to the job file", "accept"),
        ["run", job("lf.toml", Q_JOB.replace('layout = """\n#######\n#S...G#\n#######\n"""', 'layout_file = "maze.txt"')), "-o", out(), "-q"])

    # --- job files: counts and reals of every example -----------------------------------------
    for case, argv in example_mutations(repo, work, vcp):
        add(case, argv)

    # --- images: as a photo, to `vcp features` and to `vcp act` -------------------------------
    chelsea = open(os.path.join(assets, "chelsea.png"), "rb").read()
    rocket = open(os.path.join(assets, "rocket.jpg"), "rb").read()
    images = {
        "truncated.png": (chelsea[: len(chelsea) // 2], "PNG cut in half", ["truncated.png"]),
        "truncated.jpg": (rocket[: len(rocket) // 2], "JPEG cut in half", ["truncated.jpg"]),
        "noeoi.jpg": (rocket[:-2], "JPEG without its end-of-image marker", ["noeoi.jpg"]),
        "empty.png": (b"", "zero-byte image", ["empty.png"]),
        "header.png": (chelsea[:33], "PNG of its signature and IHDR only", ["header.png"]),
        "huge-side.png": (png_header_only(100000, 10), "PNG header declaring 100000 px wide", ["100000", "side", "limit", "pixels"]),
        "huge-area.png": (png_header_only(16000, 16000), "PNG header declaring 16000 x 16000 (256 Mpx)", ["pixels", "limit", "Mpx"]),
        "bomb.png": (png(9000, 8000), "decompression bomb: 72 Mpx of zeros in a small file", ["pixels", "limit", "Mpx"]),
        "zero-size.png": (png_header_only(0, 0), "PNG header declaring 0 x 0", ["zero-size.png"]),
        "text.png": (b"this is not an image\n" * 10, "text named .png", ["text.png"]),
        "gif.png": (b"GIF89a\x01\x00\x01\x00\x00\x00\x00;", "GIF named .png", ["gif.png"]),
        "crc.png": (chelsea[:20] + b"\xff" * 4 + chelsea[24:], "PNG with a corrupt IHDR", ["crc.png"]),
    }
    for name, (data, _, _) in images.items():
        write(os.path.join(work, "img", name), data)
    write(os.path.join(work, "img", "tiny.png"), png(1, 1))
    write(os.path.join(work, "img", "png-as.jpg"), chelsea)
    os.makedirs(os.path.join(work, "img", "dir.png"), exist_ok=True)
    for name, (_, description, keywords) in images.items():
        path = os.path.join(work, "img", name)
        add(Case(f"features: {description}", "refuse", keywords), ["features", path])
        add(Case(f"act: {description}", "refuse", keywords), ["act", models["rlvc"], path])
        add(Case(f"photo: {description}", "refuse", keywords),
            ["run", job(f"photo-{name}.toml", RLVC_JOB.format(photo="../img/" + name, view=48)), "-o", out(), "-q"])
    for description, path, keywords in [
        ("/dev/zero", "/dev/zero", ["/dev/zero"]),
        ("a directory", os.path.join(work, "img", "dir.png"), ["dir.png"]),
        ("a missing file", os.path.join(work, "img", "missing.png"), ["missing.png"]),
    ]:
        add(Case(f"features: image is {description}", "refuse", keywords), ["features", path])
        add(Case(f"photo: image is {description}", "refuse", keywords),
            ["run", job(f"photo-{len(cases)}.toml", RLVC_JOB.format(photo=path, view=48)), "-o", out(), "-q"])
    add(Case("features: a 1x1 image", "either", ["tiny.png"]), ["features", os.path.join(work, "img", "tiny.png")])
    add(Case("act: a 1x1 image", "either", ["tiny.png", "size", "view"]), ["act", models["rlvc"], os.path.join(work, "img", "tiny.png")])
    add(Case("photo: a 1x1 image (views larger than the photo)", "refuse", ["view", "photo"]),
        ["run", job("photo-tiny.toml", RLVC_JOB.format(photo="../img/tiny.png", view=48)), "-o", out(), "-q"])
    add(Case("features: a PNG named .jpg (decoded by content)", "either", ["png-as.jpg"]), ["features", os.path.join(work, "img", "png-as.jpg")])
    add(Case("photo: view 0", "refuse", ["view"]), ["run", job("view0.toml", RLVC_JOB.format(photo="photo.png", view=0)), "-o", out(), "-q"])
    add(Case("photo: view 2000 (over the 1024 bound)", "refuse", ["view"]), ["run", job("view2000.toml", RLVC_JOB.format(photo="photo.png", view=2000)), "-o", out(), "-q"])
    add(Case("photo: view 1000 (larger than the photo)", "refuse", ["view", "photo"]), ["run", job("view1000.toml", RLVC_JOB.format(photo="photo.png", view=1000)), "-o", out(), "-q"])
    add(Case("photo: unknown bundled name", "refuse", ["nosuchcat"]), ["run", job("nosuch.toml", RLVC_JOB.format(photo="nosuchcat", view=48)), "-o", out(), "-q"])
    add(Case("photo: as an integer", "refuse", ["photo"]), ["run", job("photoint.toml", RLVC_JOB.replace('"{photo}"', "3").format(view=48)), "-o", out(), "-q"])
    add(Case("features: --detector bogus", "refuse", ["detector", "bogus"]), ["features", "photo.png", "--detector", "bogus"])
    add(Case("features: --descriptor bogus", "refuse", ["descriptor", "bogus"]), ["features", "photo.png", "--descriptor", "bogus"])
    add(Case("features: --max-keypoints -1", "refuse", ["max-keypoints", "-1"]), ["features", "photo.png", "--max-keypoints", "-1"])
    # A cap on what is kept: a huge one keeps every keypoint, like 0.
    add(Case("features: --max-keypoints 10^12", "either", ["max-keypoints"]), ["features", "photo.png", "--max-keypoints", "1000000000000"])
    add(Case("features: -o into a missing directory", "refuse", ["nowhere"]), ["features", "photo.png", "-o", os.path.join(work, "nowhere", "x.png")])
    add(Case("control: features of a bundled photograph", "accept"), ["features", "photo.png"])

    # --- CSVs: in an extra-trees job and to `vcp predict` -------------------------------------
    good = good_csv()
    lines = good.split("\n")
    csvs = {
        "ragged.csv": ("\n".join(lines[:5] + ["0.1,0.2\n"] + lines[5:]), "ragged row", ["line", "row", "column", "field"]),
        "nan.csv": (good.replace(lines[3], "nan,0.2,0.3,1.0"), "NaN cell", ["nan", "line", "row"]),
        "inf.csv": (good.replace(lines[3], "inf,0.2,0.3,1.0"), "infinite cell", ["inf", "line", "row"]),
        "text-cell.csv": (good.replace(lines[3], "zero,0.2,0.3,1.0"), "non-numeric cell", ["zero", "line", "row"]),
        "empty.csv": ("", "empty file", ["empty", "header", "row"]),
        "header-only.csv": ("a,b,c,y\n", "header only", ["row", "empty"]),
        "binary.csv": (bytes(range(256)) * 64, "binary garbage", ["UTF-8", "utf", "line", "header", "column", "binary"]),
        "bom.csv": ("\ufeff" + good, "UTF-8 byte-order mark before the header", None),
        "huge-field.csv": (good.replace(lines[3], "1" * 5_000_000 + ",0.2,0.3,1.0"), "a 5 MB numeric field", ["line", "row", "number", "value"]),
        "dup.csv": (good.replace("a,b,c,y", "a,a,c,y", 1), "duplicate column name", ["a", "duplicate"]),
        "no-target.csv": (good.replace("a,b,c,y", "a,b,c,z", 1), "no target column", ["y", "target"]),
        "wide.csv": (",".join(f"c{i}" for i in range(100001)) + ",y\n" + ",".join(["1"] * 100002) + "\n", "100,002 columns", ["columns", "limit"]),
        "empty-cell.csv": (good.replace(lines[3], ",0.2,0.3,1.0"), "empty cell", ["line", "row", "empty"]),
        "quoted-newline.csv": (good.replace(lines[3], '"0.1\n",0.2,0.3,1.0'), "quoted field with a newline", ["line", "row"]),
        "nul.csv": (good.replace(lines[3], "0.1\x00,0.2,0.3,1.0"), "NUL byte in a cell", ["line", "row"]),
    }
    for name, (data, _, _) in csvs.items():
        write(os.path.join(work, "csv", name), data)
    predict_keywords = {"no-target.csv": None, "dup.csv": ["a", "duplicate"], "header-only.csv": None,
                        "bom.csv": None}
    for name, (_, description, keywords) in csvs.items():
        # A CSV starting with a byte-order mark is valid (the mark is dropped).
        expect = "either" if keywords is None else "refuse"
        add(Case(f"extra-trees csv: {description}", expect, keywords or []),
            ["run", job(f"et-{name}.toml", ET_JOB.format(csv="../csv/" + name)), "-o", out(), "-q"])
        if name in predict_keywords and predict_keywords[name] is None:
            continue  # a valid CSV for prediction (its attribute columns are there)
        add(Case(f"predict csv: {description}", "refuse", predict_keywords.get(name) or keywords),
            ["predict", models["et"], os.path.join(work, "csv", name)])
    for description, path, keywords in [
        ("/dev/zero", "/dev/zero", ["/dev/zero"]),
        ("a directory", os.path.join(work, "csv"), ["csv"]),
        ("missing", "nowhere.csv", ["nowhere.csv"]),
    ]:
        add(Case(f"extra-trees csv: {description}", "refuse", keywords),
            ["run", job(f"et-{len(cases)}.toml", ET_JOB.format(csv=path)), "-o", out(), "-q"])
        add(Case(f"predict csv: {description}", "refuse", keywords), ["predict", models["et"], path])
    et_variants = [
        ("target is an attribute too? target missing", ET_JOB.replace('target = "y"\n', ""), ["target"]),
        ("csv and synthetic both", ET_JOB + "[data.synthetic]\ngenerator = \"friedman1\"\nrows = 10\n", ["csv", "synthetic"]),
        ("no data at all", ET_JOB.replace('csv = "{csv}"\ntarget = "y"\n', ""), ["data", "csv"]),
        ("holdout 1.0", ET_JOB.replace('target = "y"', 'target = "y"\nholdout = 1.0'), ["holdout"]),
        ("holdout NaN", ET_JOB.replace('target = "y"', 'target = "y"\nholdout = nan'), ["holdout"]),
        ("holdout -0.5", ET_JOB.replace('target = "y"', 'target = "y"\nholdout = -0.5'), ["holdout"]),
        ("k = 0", ET_JOB.replace("n_trees = 4", "n_trees = 4\nk = 0"), ["k"]),
        ("k above the attributes", ET_JOB.replace("n_trees = 4", "n_trees = 4\nk = 50"), ["k", "attributes"]),
        ("max_depth negative", ET_JOB.replace("n_trees = 4", "n_trees = 4\nmax_depth = -1"), ["max_depth"]),
        ("split_depth 2^40", ET_JOB.replace("n_trees = 4", "n_trees = 4\nsplit_depth = 1099511627776"), ["split_depth"]),
        ("classification on a real target", ET_JOB.replace('target = "y"', 'target = "y"\nclassification = "yes"'), ["classification"]),
        ("synthetic: unknown generator", ET_JOB.replace('csv = "{csv}"\ntarget = "y"\n', "").replace("[forest]", '[data.synthetic]\ngenerator = "friedman9"\nrows = 100\n[forest]'), ["generator", "friedman9"]),
        ("synthetic: rows 10^12", ET_JOB.replace('csv = "{csv}"\ntarget = "y"\n', "").replace("[forest]", '[data.synthetic]\ngenerator = "friedman1"\nrows = 1000000000000\n[forest]'), ["rows", "cells", "limit"]),
        ("synthetic: 4 features", ET_JOB.replace('csv = "{csv}"\ntarget = "y"\n', "").replace("[forest]", '[data.synthetic]\ngenerator = "friedman1"\nrows = 100\nfeatures = 4\n[forest]'), ["features"]),
        ("synthetic: rows 0", ET_JOB.replace('csv = "{csv}"\ntarget = "y"\n', "").replace("[forest]", '[data.synthetic]\ngenerator = "friedman1"\nrows = 0\n[forest]'), ["rows"]),
        ("synthetic: noise NaN", ET_JOB.replace('csv = "{csv}"\ntarget = "y"\n', "").replace("[forest]", '[data.synthetic]\ngenerator = "friedman1"\nrows = 100\nnoise = nan\n[forest]'), ["noise"]),
        ("synthetic: test_rows 10^12", ET_JOB.replace('csv = "{csv}"\ntarget = "y"\n', "").replace("[forest]", '[data.synthetic]\ngenerator = "friedman1"\nrows = 100\ntest_rows = 1000000000000\n[forest]'), ["test_rows", "cells", "limit", "rows"]),
        ("n_trees 0", ET_JOB.replace("n_trees = 4", "n_trees = 0"), ["n_trees"]),
        ("n_trees 10^9", ET_JOB.replace("n_trees = 4", "n_trees = 1000000000"), ["n_trees", "trees"]),
        ("n_min 0", ET_JOB.replace("n_trees = 4", "n_trees = 4\nn_min = 0"), ["n_min"]),
    ]
    for i, (description, text, keywords) in enumerate(et_variants):
        add(Case(f"extra-trees job: {description}", "refuse", keywords),
            ["run", job(f"etv{i}.toml", text.format(csv="../data.csv")), "-o", out(), "-q"])
    add(Case("control: predict on the training CSV", "accept"), ["predict", models["et"], "data.csv"])
    add(Case("control: CSV with CRLF line ends", "either", ["line"]),
        ["run", job("crlf.toml", ET_JOB.format(csv="../csv/crlf.csv")), "-o", out(), "-q"])
    write(os.path.join(work, "csv", "crlf.csv"), good.replace("\n", "\r\n"))

    # --- model files ---------------------------------------------------------------------------
    def model_case(description, kind, mutate, keywords, commands=("act", "eval")):
        """Copies `kind`'s run directory, rewrites its model, and probes the commands."""
        target = os.path.join(work, "models", f"m{len(cases)}")
        shutil.copytree(models[kind], target)
        mutate(target)
        for command in commands:
            if command == "act":
                argv = ["act", target, "photo.png"]
            elif command == "eval":
                argv = ["eval", target, f"{kind}.toml", "--episodes", "2"]
            else:
                argv = ["predict", target, "data.csv"]
            add(Case(f"{command} model: {description}", "refuse", keywords), argv)

    def edit_json(fn):
        def mutate(target):
            path = os.path.join(target, "model.json")
            value = json.load(open(path))
            fn(value)
            json.dump(value, open(path, "w"))
        return mutate

    def replace_file(name, data):
        def mutate(target):
            write(os.path.join(target, name), data)
        return mutate

    def truncate(name, fraction):
        def mutate(target):
            path = os.path.join(target, name)
            data = open(path, "rb").read()
            write(path, data[: int(len(data) * fraction)])
        return mutate

    def flip(name, offset):
        def mutate(target):
            path = os.path.join(target, name)
            data = bytearray(open(path, "rb").read())
            data[offset] ^= 0xFF
            write(path, bytes(data))
        return mutate

    def remove(name):
        def mutate(target):
            os.remove(os.path.join(target, name))
        return mutate

    def set_path(path, value):
        def fn(model):
            node = model
            for key in path[:-1]:
                node = node[key]
            node[path[-1]] = value
        return fn

    for kind in ("q", "rlvc"):
        commands = ("eval",) if kind == "q" else ("act", "eval")
        model_case("empty model.json", kind, replace_file("model.json", ""), ["model.json"], commands=commands)
        model_case("model.json not JSON", kind, replace_file("model.json", "not json {"), ["model.json"], commands=commands)
        model_case("model.json cut in half", kind, truncate("model.json", 0.5), ["model.json"], commands=commands)
        model_case("model.json missing", kind, remove("model.json"), ["model.json"], commands=commands)
        model_case("model.json 100,000-deep array", kind, replace_file("model.json", "[" * 100000 + "]" * 100000), ["model.json", "recursion", "depth"], commands=commands)
        model_case("kind unknown", kind, edit_json(set_path(["kind"], "mystery")), ["kind", "mystery"], commands=commands)
        model_case("format_version 999", kind, edit_json(set_path(["format_version"], 999)), ["version", "999"], commands=commands)
        model_case("format_version -1", kind, edit_json(set_path(["format_version"], -1)), ["version"], commands=commands)
        model_case("n_actions 0", kind, edit_json(set_path(["n_actions"], 0)), ["action"], commands=commands)
        model_case("n_actions 2^40", kind, edit_json(set_path(["n_actions"], 1 << 40)), ["action"], commands=commands)
        model_case("model is an array", kind, replace_file("model.json", "[1, 2, 3]"), ["model.json"], commands=commands)
    model_case("rlvc: Q table shorter than classes x actions", "rlvc", edit_json(lambda m: m["model"]["q"]["values"].pop()), ["q", "values", "classes", "actions"])
    model_case("rlvc: Q n_states 10^9", "rlvc", edit_json(set_path(["model", "q", "n_states"], 10**9)), ["q", "states", "classes"])
    model_case("rlvc: Q value NaN (a string)", "rlvc", edit_json(lambda m: m["model"]["q"]["values"].__setitem__(0, "NaN")), ["values", "model.json"])
    model_case("rlvc: Q value 1e999", "rlvc", lambda t: write(os.path.join(t, "model.json"), open(os.path.join(t, "model.json")).read().replace('"values": [', '"values": [1e999, ', 1)), ["model.json", "number", "values"])
    model_case("rlvc: classifier n_classes 0", "rlvc", edit_json(set_path(["model", "classifier", "n_classes"], 0)), ["class"])
    model_case("rlvc: classifier leaf of class 10^6", "rlvc", edit_json(lambda m: m["model"]["classifier"]["nodes"][-1]["leaf"].__setitem__("class", 10**6)), ["class"])
    model_case("rlvc: classifier with no nodes", "rlvc", edit_json(set_path(["model", "classifier", "nodes"], [])), ["node", "classifier"])
    model_case("rlvc: classifier epsilon -1", "rlvc", edit_json(set_path(["model", "classifier", "epsilon"], -1.0)), ["epsilon"])
    model_case("rlvc: detector unknown", "rlvc", edit_json(set_path(["model", "features", "detector"], "xyz")), ["detector", "xyz"])
    model_case("rlvc: available mask short", "rlvc", edit_json(lambda m: m["model"]["q"]["available"].pop()), ["available", "q", "actions"])
    model_case("rlvc: classifier test of feature 10^6", "rlvc", edit_json(lambda m: m["model"]["classifier"].__setitem__("nodes", [{"test": {"feature": 10**6, "present": 1, "absent": 2}}, {"leaf": {"class": 0}}, {"leaf": {"class": 0}}])), ["feature", "node", "classifier", "test"])
    model_case("rlvc: classifier cycle (node 0 tests into itself)", "rlvc", edit_json(lambda m: m["model"]["classifier"].__setitem__("nodes", [{"test": {"feature": 0, "present": 0, "absent": 0}}])), ["node", "classifier", "feature", "test"])
    q_only = ("eval",)
    model_case("q: one state's row missing", "q", edit_json(lambda m: m["q"].pop()), ["q", "states", "rows"], commands=q_only)
    model_case("q: a row of 3 values for 4 actions", "q", edit_json(lambda m: m["q"][0].pop()), ["q", "actions", "row"], commands=q_only)
    model_case("q: n_states 10^12", "q", edit_json(set_path(["n_states"], 10**12)), ["states"], commands=q_only)
    model_case("q: policy action 7 of 4", "q", edit_json(lambda m: m["policy"].__setitem__(0, 7)), ["policy", "action"], commands=q_only)
    model_case("q: a Q value as a string", "q", edit_json(lambda m: m["q"][0].__setitem__(0, "NaN")), ["q", "model.json"], commands=q_only)
    add(Case("eval: a q-learning model on an rlvc job", "refuse", ["kind", "q-learning", "rlvc", "model", "task", "state"]), ["eval", models["q"], "rlvc.toml"])
    add(Case("eval: an rlvc model on a q-learning job", "refuse", ["kind", "q-learning", "rlvc", "model", "task", "image", "observation"]), ["eval", models["rlvc"], "q.toml"])
    add(Case("act: a q-learning model (no images)", "refuse", ["q-learning", "image", "model", "kind"]), ["act", models["q"], "photo.png"])
    add(Case("act: an extra-trees run directory", "refuse", ["model.json", "extra-trees", "model"]), ["act", models["et"], "photo.png"])
    add(Case("predict: an rlvc run directory", "refuse", ["model.bin", "columns.json", "rlvc"]), ["predict", models["rlvc"], "data.csv"])
    forest = lambda d, m, k: model_case(d, "et", m, k, commands=("predict",))  # noqa: E731
    forest("forest: model.bin empty", replace_file("model.bin", b""), ["model.bin"])
    forest("forest: model.bin cut in half", truncate("model.bin", 0.5), ["model.bin"])
    forest("forest: model.bin cut to 10 bytes", truncate("model.bin", 0.0005), ["model.bin"])
    forest("forest: model.bin random bytes", replace_file("model.bin", os.urandom(4096)), ["model.bin"])
    forest("forest: first byte flipped (magic)", flip("model.bin", 0), ["model.bin"])
    forest("forest: byte 4 flipped (version)", flip("model.bin", 4), ["model.bin"])
    forest("forest: byte 8 flipped (header count)", flip("model.bin", 8), ["model.bin"])
    forest("forest: byte 16 flipped (header)", flip("model.bin", 16), ["model.bin"])
    forest("forest: model.bin missing", remove("model.bin"), ["model.bin"])
    forest("forest: columns.json missing", remove("columns.json"), ["columns.json"])
    forest("forest: columns.json not JSON", replace_file("columns.json", "{"), ["columns.json"])
    forest("forest: columns.json names 2 attributes for 3", replace_file("columns.json", json.dumps({"features": ["a", "b"], "target": "y", "classes": []})), ["columns.json", "attribute", "features"])
    forest("forest: columns.json names 5 attributes for 3", replace_file("columns.json", json.dumps({"features": ["a", "b", "c", "d", "e"], "target": "y", "classes": []})), ["columns.json", "attribute", "features"])
    forest("forest: model.bin is /dev/zero", lambda t: (os.remove(os.path.join(t, "model.bin")), os.symlink("/dev/zero", os.path.join(t, "model.bin"))), ["model.bin", "/dev/zero", "regular", "limit"])

    # --- flags ---------------------------------------------------------------------------------
    flags = [
        ("run --threads 5000", ["run", "q.toml", "-o", out(), "--threads", "5000"], ["threads", "1024"]),
        ("run --threads -1", ["run", "q.toml", "-o", out(), "--threads", "-1"], ["threads", "-1"]),
        ("run --threads 2^64", ["run", "q.toml", "-o", out(), "--threads", "18446744073709551616"], ["threads"]),
        ("run --memory-mb 0", ["run", "q.toml", "-o", out(), "--memory-mb", "0"], ["memory"]),
        ("run --memory-mb 1 on the rlvc job", ["run", "rlvc.toml", "-o", out(), "--memory-mb", "1"], ["memory", "MiB"]),
        ("run --memory-mb -5", ["run", "q.toml", "-o", out(), "--memory-mb", "-5"], ["memory", "'-5'"]),
        ("run -o a non-empty directory", ["run", "q.toml", "-o", models["q"]], ["empty", models["q"]]),
        ("run -o a regular file", ["run", "q.toml", "-o", os.path.join(work, "data.csv")], ["data.csv"]),
        ("run of a missing job file", ["run", "nowhere.toml", "-o", out()], ["nowhere.toml"]),
        ("run of /dev/zero as the job file", ["run", "/dev/zero", "-o", out()], ["/dev/zero"]),
        ("run of a directory as the job file", ["run", work, "-o", out()], [os.path.basename(work), "directory"]),
        ("run with an unknown flag", ["run", "q.toml", "--turbo"], ["turbo"]),
        ("eval --episodes 0", ["eval", models["q"], "q.toml", "--episodes", "0"], ["episodes"]),
        ("eval --episodes 10^12", ["eval", models["q"], "q.toml", "--episodes", "1000000000000"], ["episodes"]),
        ("eval --seed -1", ["eval", models["q"], "q.toml", "--seed", "-1"], ["seed", "'-1'"]),
        ("eval --threads 100000", ["eval", models["q"], "q.toml", "--threads", "100000"], ["threads"]),
        ("eval --outcomes into a missing directory", ["eval", models["q"], "q.toml", "--outcomes", os.path.join(work, "nowhere", "o.csv")], ["nowhere"]),
        ("eval --outcomes is a directory", ["eval", models["q"], "q.toml", "--outcomes", work], [os.path.basename(work), "directory"]),
        ("eval of a missing model", ["eval", os.path.join(work, "nowhere"), "q.toml"], ["nowhere"]),
        ("render --episodes 10^12", ["render", "q.toml", "-o", out(), "--episodes", "1000000000000"], ["episodes"]),
        ("render --steps 10^12", ["render", "q.toml", "-o", out(), "--steps", "1000000000000"], ["steps"]),
        ("render --episodes 100000 x --steps 100000 (10^10 images)", ["render", "q.toml", "-o", out(), "--episodes", "100000", "--steps", "100000"], ["episodes", "steps", "limit"]),
        ("render -o a non-empty directory", ["render", "q.toml", "-o", models["q"]], ["empty", models["q"]]),
        ("render of a bad job", ["render", job("render-bad.toml", no_goal), "-o", out()], ["goal"]),
        ("predict -o into a missing directory", ["predict", models["et"], "data.csv", "-o", os.path.join(work, "nowhere", "p.csv")], ["nowhere"]),
        ("submit of a malformed job (checked on the client)", ["submit", job("submit-bad.toml", no_goal), "--coordinator", "http://127.0.0.1:9"], ["goal"]),
        ("submit with a non-URL coordinator", ["submit", "q.toml", "--coordinator", "not a url"], ["coordinator", "url"]),
        ("submit with a file:// coordinator", ["submit", "q.toml", "--coordinator", "file:///etc/passwd"], ["coordinator", "http"]),
        ("submit with a missing token file", ["submit", "q.toml", "--coordinator", "http://127.0.0.1:9", "--token-file", "nowhere-token"], ["nowhere-token"]),
        ("submit with a token file of binary", ["submit", "q.toml", "--coordinator", "http://127.0.0.1:9", "--token-file", os.path.join(work, "jobs", "binary.bin")], ["token"]),
        ("submit with a token of a newline", ["submit", "q.toml", "--coordinator", "http://127.0.0.1:9", "--token", "a\nb"], ["token"]),
        ("submit with a config file that is not TOML", ["submit", "q.toml", "--config", os.path.join(work, "jobs", "binary.bin")], ["binary.bin", "config"]),
        ("submit with a config file of an unknown key", ["submit", "q.toml", "--config", write(os.path.join(work, "jobs", "cfg.toml"), "coordinatr = 'x'\n")], ["coordinatr"]),
        ("coordinator --lease-ms 0", ["coordinator", "--listen", "127.0.0.1:0", "--data-dir", os.path.join(work, "cd0"), "--lease-ms", "0"], ["lease"]),
        ("coordinator --retry-budget 0", ["coordinator", "--listen", "127.0.0.1:0", "--data-dir", os.path.join(work, "cd1"), "--retry-budget", "0"], ["retry"]),
        ("coordinator --listen garbage", ["coordinator", "--listen", "here", "--data-dir", os.path.join(work, "cd2")], ["listen", "here", "address"]),
        ("coordinator --data-dir a regular file", ["coordinator", "--listen", "127.0.0.1:0", "--data-dir", os.path.join(work, "data.csv")], ["data.csv", "data-dir", "directory"]),
        ("worker --threads 100000", ["worker", "--coordinator", "http://127.0.0.1:9", "--threads", "100000"], ["threads"]),
        ("worker --cache-mb 0", ["worker", "--coordinator", "http://127.0.0.1:9", "--cache-mb", "0"], ["cache"]),
    ]
    for description, argv, keywords in flags:
        add(Case("flag: " + description, "refuse", keywords), argv, timeout=30)
    add(Case("control: run --threads 0 (one per core)", "accept"), ["run", "q.toml", "-o", out(), "--threads", "0", "-q"])

    for case, argv, timeout in cases:
        tally.record(case, run_cli(vcp, argv, work, timeout))
    if os.path.exists(os.path.join(work, "..", "..", "escape")):
        print("[local] a job name wrote outside the run directory", flush=True)
