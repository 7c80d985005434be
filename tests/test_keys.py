"""`cohesive keys`: the key folder's files and modes, the certificates as openssl reads them,
expiry, refusals, and the reader the secured processes use (``cohesive.protocols.credentials``).
"""

from __future__ import annotations

import datetime as dt
import json
import stat
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import zenoh

from cohesive.protocols.credentials import load_fleet_keys
from cohesive.protocols.errors import UserError
from cohesive.protocols.scenario import load_scenario
from tests.conftest import PAPER, Outcome

Run = Callable[..., Outcome]


@pytest.fixture
def folder(tmp_path: Path, cohesive: Run) -> Path:
    made = tmp_path / "fleet"
    outcome = cohesive("keys", "init", str(made), "--scenario", str(PAPER), "--operators", "2")
    assert outcome.code == 0, outcome.err
    return made


def openssl(*args: str) -> str:
    done = subprocess.run(["openssl", *args], capture_output=True, text=True, check=True)
    return done.stdout


def text_of(certificate: Path) -> str:
    return openssl("x509", "-in", str(certificate), "-noout", "-text")


def test_init_issues_every_identity_of_the_scenario_with_private_keys(folder: Path) -> None:
    robots = load_scenario(PAPER).robot_ids
    expected = {
        **dict.fromkeys(robots, "robot"),
        "twin": "twin",
        "router": "router",
        "operator": "operator",
        "operator-2": "operator",
        "observer": "observer",
    }
    keys = load_fleet_keys(folder)
    assert keys.table.identities == expected
    assert keys.fleet == "default"
    assert keys.robots == robots
    for name in [*expected, "ca"]:
        assert stat.S_IMODE((folder / f"{name}.key").stat().st_mode) == 0o600
        assert stat.S_IMODE((folder / f"{name}.pem").stat().st_mode) & 0o077 == 0o044


def test_certificates_chain_to_the_ca_with_cn_and_usage_as_rustls_expects(folder: Path) -> None:
    for name in ("r1", "twin", "router", "operator-2", "observer"):
        assert openssl("verify", "-CAfile", str(folder / "ca.pem"), str(folder / f"{name}.pem"))
        subject = openssl("x509", "-in", str(folder / f"{name}.pem"), "-noout", "-subject")
        assert subject.strip() == f"subject=CN = {name}"
    router = text_of(folder / "router.pem")
    assert "TLS Web Server Authentication" in router
    assert "TLS Web Client Authentication" not in router
    assert "DNS:localhost" in router
    assert "IP Address:127.0.0.1" in router
    for name in ("r1", "operator"):
        text = text_of(folder / f"{name}.pem")
        assert "TLS Web Client Authentication" in text
        assert "TLS Web Server Authentication" not in text
        assert "Subject Alternative Name" not in text
    assert "CA:TRUE" in text_of(folder / "ca.pem")


def test_the_router_names_the_hosts_it_serves(tmp_path: Path, cohesive: Run) -> None:
    made = tmp_path / "hosts"
    outcome = cohesive(
        "keys", "init", str(made), "--scenario", str(PAPER),
        "--host", "192.168.1.10", "--host", "router.lab.example",
    )  # fmt: skip
    assert outcome.code == 0, outcome.err
    text = text_of(made / "router.pem")
    assert "IP Address:192.168.1.10" in text
    assert "DNS:router.lab.example" in text
    assert "127.0.0.1" not in text
    assert "localhost" not in text


def test_days_set_every_expiry_and_list_shows_it(tmp_path: Path, cohesive: Run) -> None:
    made = tmp_path / "short"
    before = dt.datetime.now(dt.UTC)
    assert cohesive("keys", "init", str(made), "--scenario", str(PAPER), "--days", "30").code == 0
    after = dt.datetime.now(dt.UTC)
    for name in ("ca", "r1", "router"):
        end = openssl("x509", "-in", str(made / f"{name}.pem"), "-noout", "-enddate").strip()
        expires = dt.datetime.strptime(end, "notAfter=%b %d %H:%M:%S %Y GMT").replace(tzinfo=dt.UTC)
        assert before + dt.timedelta(days=30) - dt.timedelta(seconds=1) <= expires
        assert expires <= after + dt.timedelta(days=30)
    listed = cohesive("keys", "list", str(made))
    assert listed.code == 0
    lines = listed.out.splitlines()
    assert [line.split()[:2] for line in lines] == [
        [name, role] for name, role in load_fleet_keys(made).table.identities.items()
    ]
    day = f"{before + dt.timedelta(days=30):%Y-%m-%d}"
    assert all(f"expires {day}" in line for line in lines)


def test_add_issues_one_more_and_refuses_a_taken_name(folder: Path, cohesive: Run) -> None:
    added = cohesive("keys", "add", str(folder), "--observer", "lab-screen", "--days", "7")
    assert added.code == 0, added.err
    assert added.out.split()[:2] == ["lab-screen", "observer"]
    assert load_fleet_keys(folder).identity("lab-screen").role == "observer"
    assert openssl("verify", "-CAfile", str(folder / "ca.pem"), str(folder / "lab-screen.pem"))
    assert "lab-screen" in cohesive("keys", "list", str(folder)).out
    for flags in (("--robot", "r2"), ("--operator", "lab-screen"), ("--observer", "ca")):
        refused = cohesive("keys", "add", str(folder), *flags)
        assert refused.code == 2
        assert len(refused.err.splitlines()) == 1, refused.err
        assert flags[1] in refused.err
    assert "r2" in cohesive("keys", "add", str(folder), "--robot", "r2").err
    assert "already" in cohesive("keys", "add", str(folder), "--robot", "r2").err


def test_init_refuses_an_existing_key_folder(folder: Path, cohesive: Run) -> None:
    again = cohesive("keys", "init", str(folder), "--scenario", str(PAPER))
    assert again.code == 2
    assert "keys add" in again.err
    assert len(again.err.splitlines()) == 1


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (("keys", "add", "{dir}"), "--robot"),
        (("keys", "add", "{dir}", "--robot", "r5", "--observer", "x"), "--observer"),
        (("keys", "init", "{dir}/new"), "--scenario"),
        (("keys", "init", "{dir}/new", "--scenario", str(PAPER), "--days", "0"), "--days"),
        (("keys", "init", "{dir}/new", "--scenario", str(PAPER), "--host", "a b"), "--host"),
        (("keys", "init", "{dir}/new", "--scenario", str(PAPER), "--fleet", "a/b"), "--fleet"),
        (
            ("keys", "init", "{dir}/new", "--scenario", str(PAPER), "--observers", "-1"),
            "--observers",
        ),
        (("keys", "add", "{dir}", "--robot", "r/5"), "--robot"),
        (("keys", "list", "{dir}/nowhere"), "cohesive keys init"),
        (("keys", "rotate", "{dir}"), "rotate"),
    ],
)
def test_wrong_flags_are_one_line_with_exit_2(
    folder: Path, cohesive: Run, argv: tuple[str, ...], named: str
) -> None:
    outcome = cohesive(*(arg.format(dir=folder) for arg in argv))
    assert outcome.code == 2
    assert len(outcome.err.strip().splitlines()) == 1, outcome.err
    assert named in outcome.err
    assert not (folder / "new").exists()


def test_acl_prints_json5_that_zenoh_takes(folder: Path, cohesive: Run) -> None:
    printed = cohesive("keys", "acl", str(folder))
    assert printed.code == 0
    config = zenoh.Config()
    config.insert_json5("access_control", printed.out)
    assert json.loads(config.get_json("access_control/default_permission")) == "deny"
    subjects = json.loads(printed.out)["subjects"]
    names = sorted(n for subject in subjects for n in subject["cert_common_names"])
    assert names == sorted(set(load_fleet_keys(folder).names()) - {"router"})


def test_the_reader_gives_an_identity_s_files_and_role(folder: Path) -> None:
    r1 = load_fleet_keys(folder).identity("r1")
    assert (r1.role, r1.ca, r1.certificate, r1.key) == (
        "robot",
        folder / "ca.pem",
        folder / "r1.pem",
        folder / "r1.key",
    )


def test_the_reader_refuses_a_key_others_can_read(folder: Path) -> None:
    (folder / "r1.key").chmod(0o640)
    with pytest.raises(UserError, match=r"r1\.key: readable by group or others \(mode 0640\)"):
        load_fleet_keys(folder).identity("r1")
    (folder / "r1.key").chmod(0o604)
    with pytest.raises(UserError, match="chmod 600"):
        load_fleet_keys(folder).identity("r1")


def test_the_reader_refuses_an_unknown_identity_naming_those_there_are(folder: Path) -> None:
    with pytest.raises(UserError) as refused:
        load_fleet_keys(folder).identity("r9")
    message = str(refused.value)
    assert "'r9'" in message
    for name in ("r1", "r4", "twin", "operator-2", "observer"):
        assert name in message


def test_the_reader_refuses_missing_files_and_a_bad_table(folder: Path, tmp_path: Path) -> None:
    (folder / "twin.pem").unlink()
    with pytest.raises(UserError, match=r"twin\.pem: missing"):
        load_fleet_keys(folder).identity("twin")
    with pytest.raises(UserError, match=r"no fleet\.toml"):
        load_fleet_keys(tmp_path / "empty")
    table = folder / "fleet.toml"
    table.write_text(table.read_text().replace('r2 = "robot"', 'r2 = "pilot"'))
    with pytest.raises(
        UserError, match=r"fleet\.toml: identities\.r2: 'pilot' is not a role; allowed: robot, twin"
    ):
        load_fleet_keys(folder)


def test_the_reader_needs_no_cryptography() -> None:
    """A robot installs protocols and agent only; the reader must not pull cryptography."""
    code = (
        "import sys, cohesive.protocols.credentials as c;"
        "assert 'cryptography' not in sys.modules, 'cryptography imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_a_put_goes_through_a_real_mtls_router(folder: Path) -> None:
    from tests.security import client_config, secured_router

    keys = load_fleet_keys(folder)
    with (
        secured_router(keys, folder.parent) as endpoint,
        zenoh.open(client_config(keys, "observer", endpoint)) as watcher,
        zenoh.open(client_config(keys, "r1", endpoint)) as robot,
    ):
        received = watcher.declare_subscriber("cohesive/default/**", zenoh.handlers.FifoChannel(16))
        sample = None
        for _ in range(50):
            robot.put("cohesive/default/robot/r1/state", b"hello")
            time.sleep(0.1)
            if (sample := received.try_recv()) is not None:
                break
        assert sample is not None
        assert sample.payload.to_bytes() == b"hello"
