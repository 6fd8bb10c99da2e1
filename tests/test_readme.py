"""The README's library example runs as written (on files this test writes)."""

import re
from pathlib import Path

from muscleplan import demo, sim

from tests.test_capture import marker_table, write_csv

README = Path(__file__).resolve().parents[1] / "README.md"


def test_library_example_runs(tmp_path, monkeypatch):
    text = README.read_text()
    section = text[text.index("### As a library, stage by stage") :]
    code = re.search(r"```python\n(.*?)```", section, flags=re.DOTALL).group(1)
    t, q, _ = demo.expert_squat()
    write_csv(tmp_path / "expert_squat.csv", t, marker_table(sim.preset("paper"), q))
    (tmp_path / "me.toml").write_text(
        '[user]\nheight_m = 1.80\nmass_kg = 78.0\nsex = "male"\n[strength]\nquadriceps = 0.8\n'
    )
    monkeypatch.chdir(tmp_path)
    scope: dict = {}
    exec(compile(code, str(README), "exec"), scope)  # noqa: S102 - the README's own example
    assert scope["result"].feasible, scope["result"].diagnosis
    assert len(scope["keyframes"]) == 2
