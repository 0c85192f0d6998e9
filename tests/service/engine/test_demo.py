import argparse
import re

from service import demo


def test_demo_runs_and_reports_the_best(capsys):
    parser = argparse.ArgumentParser()
    demo.add_arguments(parser)
    assert demo.run(parser.parse_args(["--engine-only", "--steps", "2", "--initial", "2", "--constant"])) == 0
    out = capsys.readouterr().out
    values = [float(v) for v in re.findall(r"^\s*(?:init|\d+)\s+(\d+\.\d+)", out, flags=re.M)]
    assert len(values) == 4
    best = float(re.search(r"best f = (\d+\.\d+) mm", out).group(1))
    assert best == min(values)
    assert out.count("QUAD:IN20:") == 8 and "SOLN:IN20:121:BCTRL" in out
