"""Dataset manifests: splits, checksums, refusals, and one tiny real-driver experiment from a manifest."""

import hashlib
import json
import shutil

import pytest

from drive_irl.config import configs_dir
from drive_irl.errors import InputError
from drive_irl.experiments.dataset import read_manifest

from .conftest import DATA, run_cli

XML = DATA / "USA_US101-4_1_T-1.xml"


def sample_files(tmp_path):
    """Three small 'recordings' (the BSD US-101 sample under three benchmark ids) and their checksums."""
    src = tmp_path / "xml"
    src.mkdir()
    sums = {}
    for bid in ("USA_US101-4_1_T-1", "USA_US101-5_1_T-1", "USA_Lanker-9_1_T-1"):
        text = XML.read_text().replace("USA_US101-4_1_T-1", bid)
        (src / f"{bid}.xml").write_text(text)
        sums[f"{bid}.xml"] = hashlib.sha256(text.encode()).hexdigest()
    return src, sums


def manifest(tmp_path, src, sums, us101: str, extra: str = "") -> str:
    checks = "\n".join(f'"{k}" = "{v}"' for k, v in sums.items())
    text = f'[dataset]\nsource = "{src}"\n\n[locations.us101]\n{us101}\n{extra}\n[checksums]\n{checks}\n'
    p = tmp_path / "m.toml"
    p.write_text(text)
    return p


def test_a_manifest_is_refused_for_a_file_in_two_splits_a_glob_matching_nothing_or_a_changed_file(tmp_path):
    src, sums = sample_files(tmp_path)
    ok = 'train = ["USA_US101-4_*"]\ntest = ["USA_US101-5_*"]'
    m = read_manifest(manifest(tmp_path, src, sums, ok))
    assert m.locations["us101"] == {"train": ["USA_US101-4_1_T-1.xml"], "test": ["USA_US101-5_1_T-1.xml"]}
    both = 'train = ["USA_US101-*"]\ntest = ["USA_US101-5_1_T-1.xml"]'
    with pytest.raises(InputError, match="USA_US101-5_1_T-1.xml is in both train and test"):
        read_manifest(manifest(tmp_path, src, sums, both))
    nothing = 'train = ["USA_US101-4_*"]\ntest = ["USA_I80-*"]'
    with pytest.raises(InputError, match="'USA_I80-\\*' matches no file"):
        read_manifest(manifest(tmp_path, src, sums, nothing))
    cross = '[cross.x]\ntrain = "us101"\ntest = ["USA_US101-4_*"]\n'
    with pytest.raises(InputError, match=r"\[cross.x\]: USA_US101-4_1_T-1.xml is also in location us101"):
        read_manifest(manifest(tmp_path, src, sums, ok, cross))
    from drive_irl.experiments.dataset import scenarios

    bad = dict(sums, **{"USA_US101-4_1_T-1.xml": "0" * 64})
    m = read_manifest(manifest(tmp_path, src, bad, ok))
    with pytest.raises(InputError, match="USA_US101-4_1_T-1.xml differs from the manifest's checksum"):
        scenarios(m, m.locations["us101"]["train"], tmp_path / "w", 4.0)


def test_a_tiny_real_driver_experiment_from_a_manifest(tmp_path, capsys):
    src, sums = sample_files(tmp_path)
    splits = 'train = ["USA_US101-4_*"]\nvalidation = ["USA_US101-5_*"]\ntest = ["USA_US101-5_*"]'
    m = manifest(
        tmp_path,
        src,
        sums,
        splits.replace('validation = ["USA_US101-5_*"]\n', ""),
        '[cross.other]\ntrain = "us101"\ntest = ["USA_Lanker-*"]\n',
    )
    cfg = tmp_path / "p.toml"
    cfg.write_text("[planner]\nbudget = 64\nactions_lon = 4\nactions_lat = 4\nhorizon_steps = 4\nsubsteps = 5\n")
    tc = tmp_path / "t.toml"
    tc.write_text("[train]\nepochs = 4\n")
    args = ["experiment", "dataset", "--dataset", str(m), "--out", str(tmp_path / "o"), "--max-cycles", "3"]
    args += ["--random-seed", "7", "--random-seed", "9"]
    code, out, err = run_cli([*args, "--config", str(cfg), "--train-config", str(tc)], capsys)
    assert code == 0, err
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    loc = s["locations"]["us101"]
    assert loc["train_scenarios"] == ["USA_US101-4_1_T-1"] and loc["test_scenarios"] == ["USA_US101-5_1_T-1"]
    red = loc["test"]["reductions"]["irl_random_7"]
    assert loc["test"]["random_seeds"]["seeds"] == [7, 9]
    assert red["vs"] == "random_7" and len(red["optimal_distance_ci"]) == 2 and red["demonstrations"] >= 2
    assert s["cross"]["other"]["test_scenarios"] == ["USA_Lanker-9_1_T-1"]
    sit = loc["test"]["reductions"]["sit_random_7"]  # a situational model over each learned linear reward
    assert sit["vs"] == "irl_random_7" and "sit_expert" in s["cross"]["other"]["test"]["reward_functions"]
    assert (tmp_path / "o" / "us101" / "model_sit_expert.toml").is_file()
    took = loc["seconds"]  # where the experiment's time went
    assert set(took) == {"record", "train", "situational", "evaluate"} and all(v > 0 for v in took.values())
    assert s["elapsed_s"] >= sum(took.values()) - 0.3
    assert (tmp_path / "o" / "us101" / "per_cycle.csv").is_file() and (
        tmp_path / "o" / "other" / "per_cycle.csv"
    ).is_file()
    assert "us101: irl_random over 2 random seeds" in out and "other: irl_expert" in out
    report = (tmp_path / "o" / "report.md").read_text()
    assert "## location us101" in report and "## cross other (weights of us101)" in report
    assert "| constant_velocity |" in report and "seeds pooled" in report
    shutil.rmtree(tmp_path / "o")


def test_record_and_evaluate_take_a_dataset_split(tmp_path, capsys):
    src, sums = sample_files(tmp_path)
    m = manifest(tmp_path, src, sums, 'train = ["USA_US101-4_*"]\ntest = ["USA_US101-5_*"]')
    cfg = tmp_path / "p.toml"
    cfg.write_text("[planner]\nbudget = 64\nactions_lon = 4\nactions_lat = 4\nhorizon_steps = 4\nsubsteps = 5\n")
    common = ["--dataset", str(m), "--config", str(cfg), "--max-cycles", "2"]
    code, out, err = run_cli(["record", "--split", "us101/train", "--out", str(tmp_path / "b.h5"), *common], capsys)
    assert code == 0, err
    from drive_irl.irl.buffer import read_buffer

    assert {s["scenario"] for s in read_buffer(tmp_path / "b.h5").sources} == {"USA_US101-4_1_T-1"}
    args = [
        "evaluate",
        "--split",
        "us101/test",
        "--weights",
        f"e={configs_dir() / 'weights' / 'expert.toml'}",
        "--out",
        str(tmp_path / "e"),
        *common,
    ]
    code, out, err = run_cli(args, capsys)
    assert code == 0, err
    assert "USA_US101-5_1_T-1" in (tmp_path / "e" / "per_cycle.csv").read_text()
    code, out, err = run_cli(["record", "--split", "us101/nope", "--out", str(tmp_path / "c.h5"), *common], capsys)
    assert code == 1 and "no split of" in err and "us101/train" in err


def test_an_unknown_location_or_a_broken_manifest_leaves_no_output(tmp_path, capsys):
    src, sums = sample_files(tmp_path)
    m = manifest(tmp_path, src, sums, 'train = ["USA_US101-4_*"]\ntest = ["USA_US101-5_*"]')
    out = tmp_path / "o"
    code, _, err = run_cli(
        ["experiment", "dataset", "--dataset", str(m), "--location", "mars", "--out", str(out)], capsys
    )
    assert code == 1 and "unknown location 'mars'; the manifest has us101" in err and not out.exists()
    (tmp_path / "bad.toml").write_text("[locations.a]\ntrain = [")
    code, _, err = run_cli(
        ["experiment", "dataset", "--dataset", str(tmp_path / "bad.toml"), "--out", str(out)], capsys
    )
    assert code == 1 and "not a readable TOML file" in err and not out.exists()


def test_import_manifest_writes_splits_and_checksums_that_read_back(tmp_path, capsys, monkeypatch):
    """import manifest over a folder of imported JSON (the packaged samples): the splits and each file's SHA-256
    (of the XML it came from); a pattern that matches nothing and an existing --out are one-line errors that
    write nothing."""
    monkeypatch.chdir(tmp_path)
    code, _, err = run_cli(["import", "commonroad", "--sample", "--out", "sample"], capsys)
    assert code == 0, err
    args = ["import", "manifest", "sample", "--location", "ngsim", "--train", "USA_Peach*"]
    code, out, err = run_cli([*args, "--test", "USA_US101-4_1*", "--out", "m.toml"], capsys)
    assert code == 0 and "1 train file(s)" in out and "1 test file(s)" in out, err
    m = read_manifest(tmp_path / "m.toml")
    assert m.locations["ngsim"] == {"train": ["USA_Peach-4_8_T-1.xml"], "test": ["USA_US101-4_1_T-1.xml"]}
    assert m.checksums["USA_US101-4_1_T-1.xml"] == hashlib.sha256(XML.read_bytes()).hexdigest()
    code, _, err = run_cli([*args, "--test", "USA_US101-4_1*", "--out", "m.toml"], capsys)
    assert code == 1 and "exists" in err
    code, _, err = run_cli([*args, "--test", "nothing*", "--out", "n.toml"], capsys)
    assert code == 1 and "--test 'nothing*' matches no file of sample" in err and not (tmp_path / "n.toml").exists()
