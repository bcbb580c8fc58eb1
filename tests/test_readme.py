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
