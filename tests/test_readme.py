"""The README's Python API example runs as written (from a scratch folder)."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_python_api_example_runs(tmp_path, monkeypatch, capsys):
    text = (ROOT / "README.md").read_text()
    block = re.search(r"### Python API\n.*?```python\n(.*?)```", text, re.S).group(1)
    (tmp_path / "runs").mkdir()
    (tmp_path / "runs" / "quick.toml").write_text((ROOT / "runs" / "quick.toml").read_text())
    monkeypatch.chdir(tmp_path)
    exec(compile(block, "README.md", "exec"), {})
    e, z, c_mean, eq2 = capsys.readouterr().out.replace("[", " ").replace("]", " ").split()[-4:]
    assert abs(float(c_mean) - float(eq2)) < 1e-9  # eq. 2 holds exactly on the torus
    assert (tmp_path / "out" / "api" / "run.h5").is_file()


def test_readme_result_tables_are_what_the_ensemble_prints_from_the_committed_data():
    """Every '<!-- taichi-dem ensemble|bench-table ARGS -->' block of the README equals the
    command's output on the committed results (results/*/manifest.json and sweep.csv, the
    benchmark rows of results/bench), byte for byte."""
    from taichi_dem.tools import readme_results

    text = (ROOT / "README.md").read_text(encoding="utf-8")
    found = readme_results.blocks(text)
    assert any(c.startswith("ensemble results/paper_ensemble") for c, _ in found)
    assert any(c.startswith("bench-table results/bench/") for c, _ in found)
    for command, body in found:
        assert body == readme_results.render(command, ROOT), f"README block 'taichi-dem {command}'"


def test_readme_results_tool_rewrites_stale_blocks_and_check_reports_them(tmp_path):
    import json

    from taichi_dem.tools import readme_results

    sweep = tmp_path / "res"
    sweep.mkdir()
    runs = [{"name": f"seed={s}", "overrides": {"system.seed": s}} for s in (1, 2)]
    (sweep / "manifest.json").write_text(json.dumps({"base_config": {"physics": {"friction": 0.5}},
                                                     "runs": runs}))
    (sweep / "sweep.csv").write_text("run,system.seed,index,p_ext,P_star,e\n"
                                     "seed=1,1,0,0.01,0.02,1.0\nseed=2,2,0,0.01,0.02,1.2\n")
    readme = tmp_path / "README.md"
    readme.write_text("# x\n<!-- taichi-dem ensemble res --markdown -->\nold numbers\n<!-- end -->\ntail\n")
    assert readme_results.main(["--check", str(readme)]) == 1
    assert "old numbers" in readme.read_text()  # --check writes nothing
    assert readme_results.main([str(readme)]) == 0
    text = readme.read_text()
    assert "old numbers" not in text and "| 1 | 0.02 | 2 | 1.1 ± 1.3 |" in text and text.endswith("<!-- end -->\ntail\n")
    assert readme_results.main(["--check", str(readme)]) == 0
    rows = tmp_path / "bench.jsonl"
    rows.write_text('{"what": "engine", "scene": "dense", "n": 100, "threads": 1, "kernel": "serial", '
                    '"particle_steps_per_s": 2e6, "pairs_listed": 250}\n')
    readme.write_text("<!-- taichi-dem bench-table bench.jsonl --table engine -->\n<!-- end -->\n")
    assert readme_results.main(["--check", str(readme)]) == 1
    assert readme_results.main([str(readme)]) == 0
    assert "| 100 | 2.50 | 2.00 M | serial (1.00) |" in readme.read_text()
    assert readme_results.main(["--check", str(readme)]) == 0
