"""sitl-plant refuses a bad command line with one clear line naming what was wrong."""

import pytest

from sitl_plant import cli


@pytest.mark.parametrize("args, message", [
    (["--mavlink", "udpout:127.0.0.1"], "udpout:127.0.0.1: port must be a number in 1..65535"),
    (["--mavlink", "tcp:127.0.0.1:5760"], "tcp:127.0.0.1:5760: not a UDP endpoint (expected udpin:HOST:PORT or udpout"),
    (["--clock", "fast"], "--clock must be realtime, lockstep or speedup:N"),
    (["--set", "NOPE=1"], "unknown parameter 'NOPE'"),
    (["--set", "SIM_MASS=-1"], "SIM_MASS: -1 is outside"),
    (["--set", "SIM_MASS=heavy"], "SIM_MASS: value 'heavy' is not a number"),
    (["--set", "SIM_W_MAX=50"], "not enough to lift"),
    (["--set", "SIM_T_TAU=0.0002"], "SIM_T_TAU: 0.0002 is outside"),
    (["--wind", "z=storm:1"], "kind must be one of"),
    (["--wind", "paper:strong"], "--wind paper:AMP needs a number"),
    (["--params", "/nonexistent/params.txt"], "cannot read parameter file"),
    (["--sysid", "0"], "--sysid must be 1..250"),
    (["--profile", "px5"], "--profile must be px4 or ideal, got 'px5'"),
    (["--cpu", "4096"], "--cpu 4096: not one of this process's CPUs (0"),
])
def test_bad_command_line_fails_with_a_named_reason(args, message, capsys):
    assert cli.main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("sitl-plant: ") and message in err and err.count("\n") == 1


def test_param_file_lines_are_checked(tmp_path, capsys):
    f = tmp_path / "p.txt"
    f.write_text("# comment\nSIM_MASS 0.7\nCOM_OF_LOSS_T=0.5\nBOGUS_NAME 3\n")
    assert cli.main(["--params", str(f)]) == 2
    assert f"{f}:4: unknown parameter 'BOGUS_NAME'" in capsys.readouterr().err


def test_the_profile_is_px4_unless_ideal_is_asked_for():
    assert cli.build_config(cli._parser().parse_args([])).profile == "px4"
    assert cli.build_config(cli._parser().parse_args(["--profile", "ideal"])).profile == "ideal"
