"""What bad input gets: one line naming the thing, the value and what was expected, and exit status 2."""

import numpy as np
import pytest

import fdi
from fdi.cli import main


def run_cli(capsys, *argv):
    code = main(list(argv))
    err = capsys.readouterr().err.strip().splitlines()
    return code, err


def test_unstable_poles_are_refused_on_the_command_line(capsys):
    code, err = run_cli(capsys, "design", "--poles=1,2,3,4")
    assert code == 2 and len(err) == 1
    assert "poles [1.0, 2.0, 3.0, 4.0] are not in the open left half-plane" in err[0]


def test_json_under_a_file_is_one_line(capsys, tmp_path):
    (tmp_path / "afile").write_text("")
    code, err = run_cli(capsys, "design", "--json", str(tmp_path / "afile" / "d.json"))
    assert code == 2 and err == [f"fdi: error: {tmp_path / 'afile' / 'd.json'}: Not a directory"]


@pytest.mark.parametrize("value,reason", [([[0.0] * 3] * 5 + [[0.0, 0.0]], "rows of different lengths"),
                                          ("B", "the text 'B'"), ([["a"] * 3] * 6, "entries that are not numbers")])
def test_matrices_are_checked_in_the_fields_own_words(value, reason):
    with pytest.raises(fdi.DimensionError, match=f"B must be a matrix of numbers; got {reason}"):
        fdi.LinearModel(A=np.zeros((6, 6)), B=value, C=np.eye(6), c=np.zeros(6))


def _todo_string_initial_state_is_named():
    with pytest.raises(fdi.ScenarioError, match="x0 must be 6 finite numbers|x0 must be a vector of numbers"):
        fdi.Scenario(x0="0,0,0,0,0,0")
