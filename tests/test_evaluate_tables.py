"""Table aggregation on hand-made results: means, sample stds, layout, Table II, sensor comparison."""
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import evaluate
import schema


def result(task, modalities, successes, seed, variation=None, episodes=10):
    return {"task": task, "tactile": evaluate.tactile_of(modalities), "modalities": modalities, "train_seed": seed,
            "variation": variation, "configs": "held-out", "episodes": episodes, "successes": successes,
            "preset": "quick", "skin_instance": 0, "config_seed": None, "checkpoint": "x", "results": []}


def test_cell_is_mean_and_sample_std():
    assert evaluate.cell([0.0, 1.0, 1.0]) == "0.7 +- 0.6"  # the paper's USB cam row
    assert evaluate.cell([5.0]) == "5.0 (1 seed)"
    assert evaluate.cell([]) == "-"


def test_table_one_layout_and_values():
    rs = [result("plug", ["cam", "wrist"], s, i) for i, s in enumerate((2, 4, 3))]
    rs += [result("plug", ["cam", "wrist", "skin"], s, i) for i, s in enumerate((8, 9, 10))]
    rs += [result("card", ["cam", "wrist", "skin"], 10, 0)]
    rs += [result("plug", ["cam", "wrist", "skin"], 1, 0, episodes=1)]  # a still of the first configuration
    rs += [result("plug", ["cam", "wrist", "skin"], 0, 0, variation="color")]  # not in Table I
    rs += [dict(result("plug", ["cam", "wrist", "skin"], 0, 3), ablate_skin=True)]  # a diagnostic, not a seed
    rs += [dict(result("plug", ["cam", "wrist", "skin"], 0, 4), ensemble_k=-10.0)]  # so is other smoothing
    text, cells = evaluate.table_one(rs)
    lines = text.splitlines()
    assert lines[0].startswith("| tactile | modalities | plug (sim) | card (sim) | plug (paper) | card (paper)")
    assert lines[2] == "| none | cam,wrist | 3.0 +- 1.0 | - | 3.6 +- 0.5 | 1.3 +- 0.5 |"
    assert lines[3] == "| skin | cam,wrist | 9.0 +- 1.0 | 10.0 (1 seed) | 6.6 +- 1.5 | 1.0 +- 1.0 |"
    assert cells[("skin", "cam,wrist", "plug")] == [8.0, 9.0, 10.0]


def test_table_one_never_pools_presets():
    rs = [result("plug", ["cam", "wrist", "skin"], s, i) for i, s in enumerate((4, 3))]
    rs += [dict(result("plug", ["cam", "wrist", "skin"], 1, 0), preset="quick-h3")]
    text, cells = evaluate.table_one(rs)
    assert cells[("skin", "cam,wrist [quick]", "plug")] == [4.0, 3.0]
    assert cells[("skin", "cam,wrist [quick-h3]", "plug")] == [1.0]
    assert "| skin | cam,wrist [quick-h3] | 1.0 (1 seed) | 6.6 +- 1.5 |" in text  # the paper's row beside it


def test_table_two_pairs_visk_with_vision_only_of_the_same_modalities():
    rs = [result("plug", ["cam", "wrist"], 1, 0, variation="color"),
          result("plug", ["cam", "wrist", "skin"], 6, 0, variation="color"),
          result("plug", ["cam", "wrist", "skin"], 8, 1, variation="color"),
          result("plug", ["cam", "wrist", "skin"], 9, 0),
          result("plug", ["cam", "wrist", "skin"], 3, 0, variation="shape"),
          result("plug", ["cam"], 0, 0, variation="color"),  # its own row, never pooled with cam,wrist
          result("plug", ["cam", "wrist", "digit"], 0, 0, variation="color"),  # DIGIT: not in Table II
          result("plug", ["cam", "wrist"], 5, 0)]
    lines = evaluate.table_two(rs).splitlines()
    assert lines[0] == "| task | modalities | variation | vision-only | ViSk | vision-only (paper) | ViSk (paper) |"
    assert lines[2:] == ["| plug | cam | color | 0.0 (1 seed) | - | 1/10 | 1/10 |",
                         "| plug | cam,wrist | in-domain | 5.0 (1 seed) | 9.0 (1 seed) | 5/10 | 8/10 |",  # the paper's order
                         "| plug | cam,wrist | shape | - | 3.0 (1 seed) | 2/10 | 6/10 |",
                         "| plug | cam,wrist | color | 1.0 (1 seed) | 7.0 +- 1.4 | 1/10 | 1/10 |"]
    assert evaluate.table_two([result("plug", ["cam", "wrist", "skin"], 9, 0)]) == ""  # no variation: no table


def test_reproduce_with_variations_evaluates_only_the_missing_ones(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(evaluate, "stage", lambda cmd, label: calls.append(cmd))
    (tmp_path / "demos" / "plug.zarr").mkdir(parents=True)
    for row in ("cam-wrist", "cam-wrist-skin"):
        evals = tmp_path / "runs" / f"plug_{row}_quick_s0" / "eval"
        evals.mkdir(parents=True)
        for v in (None, "color"):  # trained, evaluated in-domain and on one variation
            (evals / f"{evaluate.result_name(v)}.json").write_text("{}")
    result = CliRunner().invoke(evaluate.app, ["reproduce", "--quick", "--variations", "--root", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert calls[0][:2] == ["record.py", "--task"] and "--resume" in calls[0]
    evaluated = [(c[3].rsplit("_", 3)[1], c[5]) for c in calls if c[:2] == ["evaluate.py", "run"]]
    assert evaluated == [(row, v) for row in ("cam-wrist", "cam-wrist-skin") for v in ("ground-pin", "shape", "size")]
    assert calls[-1][:2] == ["evaluate.py", "table"] and not any(c[0] == "train.py" for c in calls)


def test_reproduce_tables_every_run_evaluated_under_its_root(tmp_path, monkeypatch):
    """A study run a row at a time keeps one table and chart: runs of earlier calls are tabled too, runs
    never evaluated (a training stopped early) are not."""
    calls = []
    monkeypatch.setattr(evaluate, "stage", lambda cmd, label: calls.append(cmd))
    (tmp_path / "demos" / "plug.zarr").mkdir(parents=True)
    for row in ("cam", "cam-wrist", "cam-wrist-skin"):  # cam: an earlier call's row
        evals = tmp_path / "runs" / f"plug_{row}_quick_s0" / "eval"
        evals.mkdir(parents=True)
        (evals / f"{evaluate.result_name()}.json").write_text("{}")
    (tmp_path / "runs" / "plug_cam-skin_quick_s0" / "checkpoints").mkdir(parents=True)  # trained, not evaluated
    result = CliRunner().invoke(evaluate.app, ["reproduce", "--quick", "--root", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert calls[-1][:2] == ["evaluate.py", "table"] and calls[-1][-2:] == ["--plot", str(tmp_path / "table1.png")]
    tabled = [Path(a).name for a in calls[-1][2:-2]]
    assert tabled == ["plug_cam-wrist-skin_quick_s0", "plug_cam-wrist_quick_s0", "plug_cam_quick_s0"]


def rollout_row(success, lined_up, closest, offset=None, path=None, command=None, toward=None):
    row = {"success": success, "lined_up": lined_up, "closest_mm": closest}
    row = row if offset is None else {**row, "face_offset_mm": offset, "face_path_mm": path}
    row = row if command is None else {**row, "face_command_mm": command}
    return row if toward is None else {**row, "touch_toward_mm": toward}


def test_table_runs_counts_lined_up_rollouts_against_insertions_per_evaluation():
    visk = dict(result("plug", ["cam", "wrist", "skin"], 1, 0, episodes=3),
                results=[rollout_row(True, True, -0.2, 1.0, 10.0, 0.5, 0.2),
                         rollout_row(False, True, 0.05, 2.0, 30.0, 0.02, -0.01),
                         rollout_row(False, False, 4.0, 5.0, 20.0, 0.031)])
    ablated = dict(visk, ablate_skin=True, successes=0, results=[rollout_row(False, False, 3.0, 4.0, 8.0)] * 3,
                   episodes=3)
    old = dict(result("plug", ["cam", "wrist"], 0, 0, episodes=1), results=[{"success": False, "closest_mm": 7.5}])
    book = dict(result("book", ["cam", "wrist"], 0, 0, episodes=1), results=[{"success": False, "tilt_deg": 3.0}])
    lines = evaluate.table_runs([visk, ablated, old, book]).splitlines()
    assert len(lines) == 5  # header, rule, three plug evaluations; book has no holes to line up with
    part = "3 of the 10 held out"  # hand-made evaluations of a few configurations
    assert lines[2] == "| plug | cam,wrist | quick | 0 | 1 of the 10 held out | 0/1 | - | 7.50 | - | - | - | - |"
    assert lines[3] == (f"| plug | cam,wrist,skin | quick | 0 | {part} | 1/3 | 2/3 | 0.05 | 2.00 | 20.00 | 0.031 | "
                        "0.095 |")  # the median of the two rollouts that touched
    assert lines[4] == (f"| plug | cam,wrist,skin | quick | 0 | {part}, skin frozen at test | 0/3 | 0/3 | 3.00 | "
                        "4.00 | 8.00 | - | - |")
    assert evaluate.table_runs([book]) == ""


def test_table_command_reads_run_folders_and_writes_a_chart_only_when_asked(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for i, (mods, s) in enumerate([(["cam", "wrist"], 3), (["cam", "wrist", "skin"], 7)]):
        (tmp_path / f"r{i}" / "eval").mkdir(parents=True)
        (tmp_path / f"r{i}" / "eval" / "in-domain.json").write_text(json.dumps(result("usb", mods, s, 0)))
    out = CliRunner().invoke(evaluate.app, ["table", str(tmp_path / "r0"), str(tmp_path / "r1"),
                                            "--plot", str(tmp_path / "t.png")])
    assert out.exit_code == 0, out.output
    assert "| skin | cam,wrist | 7.0 (1 seed) |" in out.output
    assert (tmp_path / "t.png").stat().st_size > 1000
    before = sorted(tmp_path.rglob("*"))
    out = CliRunner().invoke(evaluate.app, ["table", str(tmp_path / "r0")])
    assert out.exit_code == 0 and "bar chart" not in out.output
    assert sorted(tmp_path.rglob("*")) == before  # printing a table writes no file


def test_chart_is_drawn_even_when_the_reader_of_the_tables_stops_early(tmp_path):
    (tmp_path / "r0" / "eval").mkdir(parents=True)
    (tmp_path / "r0" / "eval" / "in-domain.json").write_text(json.dumps(result("usb", ["cam", "wrist"], 3, 0)))

    def closed_pipe(*args, **kwargs):  # what `evaluate.py table ... | head -1` meets at a print past the first
        raise BrokenPipeError

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr("builtins.print", closed_pipe)
        out = CliRunner().invoke(evaluate.app, ["table", str(tmp_path / "r0"), "--plot", str(tmp_path / "t.png")])
    assert isinstance(out.exception, BrokenPipeError)
    assert (tmp_path / "t.png").stat().st_size > 1000


def test_bar_heights_tell_a_cell_never_run_from_a_measured_zero():
    heights = evaluate.bar_heights([[0.0, 0.0, 0.0], [], [2.0, 4.0]])
    assert heights[0] == 0.0 and np.isnan(heights[1]) and heights[2] == 3.0


def test_parse_tasks_keeps_the_order_given_and_names_the_first_unknown_one():
    assert schema.parse_tasks("usb, plug") == ["usb", "plug"]
    with pytest.raises(ValueError, match="unknown task 'peg'; allowed: plug, usb, card, book"):
        schema.parse_tasks("plug,peg,nut")
    with pytest.raises(ValueError, match="unknown task ' , '"):
        schema.parse_tasks(" , ")


@pytest.mark.parametrize("args, message", [
    (["table", "/nonexistent"], "no evaluation results found"),
    (["run", "--ckpt", "/nonexistent"], "no checkpoint at"),
    (["compare-sensors", "--task", "card", "/x"], "compares sensors on plug and usb"),
    (["reproduce", "--tasks", "peg"], "unknown task 'peg'"),
    (["reproduce", "--rows", "cam,nose"], "unknown modality 'nose'"),
])
def test_usage_errors_exit_2_with_one_line(args, message):
    out = CliRunner().invoke(evaluate.app, args)
    assert out.exit_code == 2 and message in out.output


def test_corrupt_checkpoint_is_a_usage_error(tmp_path):
    bad = tmp_path / "last.pt"
    bad.write_bytes(b"not a checkpoint")
    out = CliRunner().invoke(evaluate.app, ["run", "--ckpt", str(bad)])
    assert out.exit_code == 2 and "not a readable checkpoint" in out.output


def test_compare_sensors_pools_seeds_and_leaves_out_diagnostics(tmp_path):
    import torch

    ckpt = tmp_path / "digit.pt"
    torch.save({"config": {"digit_mode": "first"}}, ckpt)
    rows = [result("plug", ["cam", "wrist", "skin"], 6, 0), result("plug", ["cam", "wrist", "skin"], 4, 1),
            dict(result("plug", ["cam", "wrist", "skin"], 0, 2), ablate_skin=True),
            dict(result("plug", ["cam", "wrist", "digit"], 2, 0), checkpoint=str(ckpt)),
            result("plug", ["cam", "wrist"], 9, 0)]  # no touch: not a sensor
    for i, r in enumerate(rows):
        (tmp_path / f"r{i}" / "eval").mkdir(parents=True)
        (tmp_path / f"r{i}" / "eval" / "x.json").write_text(json.dumps(r))
    out = CliRunner().invoke(evaluate.app, ["compare-sensors", "--task", "plug",
                                            *[str(tmp_path / f"r{i}") for i in range(len(rows))]])
    assert out.exit_code == 0, out.output
    assert "| AnySkin, cam,wrist | 5.0 +- 1.4 |" in out.output
    assert "| DIGIT (minus first frame), cam,wrist | 2.0 (1 seed) |" in out.output
    assert "cam,wrist: AnySkin 5.0 vs best DIGIT 2.0: +150%" in out.output


def test_every_task_holds_out_the_configurations_the_tables_count():
    from sim.tasks import TASKS

    counts = {name: len(task().held_out_configs()) for name, task in TASKS.items()}
    assert counts == dict.fromkeys(TASKS, evaluate.HELD_OUT)
