"""The access file parser and its rules, the host names a server believes, and MSG without paths."""

import socket

import pytest

from service.ca_server import believed_host
from service.daemon import access
from service.daemon.access import COMMAND_PVS, AccessFileError, parse
from service.daemon.runner import Runner
from service.daemon.server import RunControl, hide_paths
from service.store import RunStore

SITE = """
# a site's rules
UAG(ops) {alice, "bob"}
UAG(safety) {carol}
HAG(cr) {OPI1, opi2.example.org}
ASG(DEFAULT) {
    RULE(1, READ)
    RULE(1, WRITE, TRAPWRITE) { UAG(ops) HAG(cr) }
}
ASG(DRY_RUN) { RULE(0, WRITE) { UAG(ops) UAG(safety) } }
ASG(TARGET_RUN) { }
"""


def test_a_rule_needs_both_its_user_group_and_its_host_group():
    rules = parse(SITE, "site.acf")
    assert rules.may_write("CMD", "opi1", "alice") and rules.may_write("CONFIG", "opi2.example.org", "bob")
    assert not rules.may_write("CMD", "opi3", "alice")  # right user, wrong host
    assert not rules.may_write("CMD", "opi1", "carol")  # right host, wrong user
    assert not rules.may_write("CMD", "opi2", "alice")  # no short-name matching: names compare whole
    assert not rules.may_write("CMD", None, None)


def test_host_names_ignore_case_and_user_names_do_not():
    rules = parse(SITE)
    assert rules.may_write("CMD", "Opi1", "alice") and rules.may_write("CMD", "OPI2.EXAMPLE.ORG", "alice")
    assert not rules.may_write("CMD", "opi1", "Alice")


def test_a_pv_follows_its_own_asg_else_default():
    rules = parse(SITE)
    # DRY_RUN: two UAGs in one rule (either will do), no HAG (any host)
    assert rules.may_write("DRY_RUN", "anywhere", "carol") and rules.may_write("DRY_RUN", "anywhere", "alice")
    assert not rules.may_write("DRY_RUN", "opi1", "mallory")
    # an ASG without rules: nobody, even those DEFAULT allows
    assert not rules.may_write("TARGET_RUN", "opi1", "alice")
    assert rules.writers()["TARGET_RUN"] == ["nobody"]


def test_read_only_pvs_are_never_writable_whatever_the_rules():
    rules = parse("ASG(DEFAULT) { RULE(1, WRITE) }")
    assert all(rules.may_write(pv, "h", "u") for pv in COMMAND_PVS)  # a RULE without groups: anyone
    assert not rules.may_write("STATE", "h", "u") and not rules.may_write("MSG", "h", "u")


def test_without_default_only_named_pvs_are_writable():
    rules = parse("ASG(CMD) { RULE(1, WRITE) }")
    assert rules.may_write("CMD", "h", "u") and not rules.may_write("CONFIG", "h", "u")


def test_the_default_rules_let_this_host_write_and_nobody_else():
    rules = access.loopback_only()
    for host in ("localhost", "127.0.0.1", socket.gethostname(), socket.gethostname().upper()):
        assert all(rules.may_write(pv, host, "anyone") for pv in COMMAND_PVS), host
    assert not rules.may_write("CMD", "opi1", "alice") and not rules.may_write("CMD", "10.0.0.7", "alice")
    assert not any(access.read_only().may_write(pv, "localhost", "root") for pv in COMMAND_PVS)


@pytest.mark.parametrize("text, message", [
    ("UAG(ops) {alice bob}", "x.acf:1: expected ',' or '}' after 'alice', found 'bob'"),
    ("\n\nASG(DEFAULT) { RULE(1, WIRTE) }", "x.acf:3: RULE: access must be NONE, READ or WRITE, not 'WIRTE'"),
    ("ASG(DEFAULT) { RULE(one, WRITE) }", "x.acf:1: RULE: the level must be a number, not 'one'"),
    ("ASG(DRYRUN) { }", "x.acf:1: ASG(DRYRUN): Heron's groups are DEFAULT and the command PVs"),
    ("ASG(DEFAULT) {\n RULE(1, WRITE) { UAG(ops) }\n}", "x.acf:2: UAG(ops) is not defined"),
    ("HAG(cr) {a}\nHAG(cr) {b}", "x.acf:2: HAG(cr) is defined twice"),
    ("ASG(DEFAULT) {\n INPA(LI:OK)\n RULE(1, WRITE) }", "x.acf:2: INPA: not supported"),
    ('ASG(DEFAULT) { RULE(1, WRITE) { CALC("A=1") } }', "x.acf:1: CALC: not supported"),
    ("UAG(ops) {alice;}", "x.acf:1: unexpected character ';'"),
    ("UAG(ops) {alice,", "x.acf: the file ends where a user name was expected"),
    ("GROUP(x)", "x.acf:1: expected UAG, HAG or ASG, found 'GROUP'"),
])
def test_errors_name_the_file_and_the_line(text, message):
    with pytest.raises(AccessFileError) as err:
        parse(text, "x.acf")
    assert str(err.value).startswith(message), str(err.value)


def test_a_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(AccessFileError, match="access file .*nope.acf: No such file or directory"):
        access.load(tmp_path / "nope.acf")


def test_the_command_pvs_are_exactly_the_writable_pvs_served(tmp_path):
    runner = Runner(RunStore(tmp_path / "s.sqlite"), tmp_path, lambda: None)
    group = RunControl(prefix="X:", runner=runner)
    writable = {name.removeprefix("X:") for name, spec in group.pvdb.items() if not spec.pvspec.read_only}
    assert writable == set(COMMAND_PVS)


@pytest.mark.parametrize("asserted, peer, ours, believed", [
    ("opi1", "127.0.0.1", "127.0.0.1", "opi1"),  # on this host: its claim stands
    ("opi1", "10.0.0.5", "10.0.0.5", "opi1"),  # connected from our own address: on this host
    ("opi1", "10.0.0.7", "10.0.0.5", "opi1"),  # another host's claim to be opi1: unverifiable, believed
    ("localhost", "10.0.0.7", "10.0.0.5", "10.0.0.7"),  # another host claiming to be this one
    (socket.gethostname(), "10.0.0.7", "10.0.0.5", "10.0.0.7"),
    ("10.0.0.9", "10.0.0.7", "10.0.0.5", "10.0.0.7"),  # an address it does not connect from
    ("10.0.0.7", "10.0.0.7", "10.0.0.5", "10.0.0.7"),
    (None, "10.0.0.7", "10.0.0.5", "10.0.0.7"),  # no name sent: known by its address
    (None, "127.0.0.1", "127.0.0.1", "127.0.0.1"),
])
def test_a_server_believes_a_host_name_unless_it_can_see_it_is_false(asserted, peer, ours, believed):
    assert believed_host(asserted, peer, ours) == believed


def test_remote_claims_to_be_this_host_do_not_pass_the_default_rules():
    rules = access.loopback_only()
    assert not rules.may_write("CMD", believed_host("localhost", "10.0.0.7", "10.0.0.5"), "root")


@pytest.mark.parametrize("text, shown", [
    ("no run config 'x' in /etc/heron/configs; known: a", "no run config 'x' in configs; known: a"),
    ("no model file /tmp/p-1/x/m.yaml; nothing written", "no model file m.yaml; nothing written"),
    ("[Errno 13] Permission denied: '/var/lib/heron/runs.sqlite'", "[Errno 13] Permission denied: 'runs.sqlite'"),
    ("objective sx/sy at 1/2 of http://h/p, a / b", "objective sx/sy at 1/2 of http://h/p, a / b"),
])
def test_msg_shows_file_names_never_absolute_paths(text, shown):
    assert hide_paths(text) == shown
