"""Who may write the run-control PVs: host and user rules in a subset of EPICS Access Security (ACF) syntax.

    UAG(ops) {alice, bob}                 # user access group
    HAG(cr)  {opi1, opi2}                 # host access group
    ASG(DEFAULT) {                        # rules for every command PV without an ASG of its own
        RULE(1, WRITE) { UAG(ops) HAG(cr) }
    }
    ASG(DRY_RUN) { RULE(1, WRITE) { UAG(ops) } }

A command PV (CMD, CONFIG, TARGET_RUN, SEED_RUN, DRY_RUN) follows the ASG of its own name, else ASG(DEFAULT);
with no ASG(DEFAULT), a PV without its own ASG is written by nobody. A RULE grants WRITE when the
client's user is in one of its UAGs (any user if it names none) and its host in one of its HAGs (any
host if it names none). Every other PV is read-only, and every client may read every PV: READ and NONE
rules are accepted, so a site's habits parse, and change nothing. Heron's PVs are all level-0 fields,
so a rule of any level applies; TRAPWRITE is accepted (the daemon logs every write anyway). Host names
compare without case, user names with case, as in EPICS. INP and CALC (rules that depend on a PV's
value) are not supported.
"""

from __future__ import annotations

import re
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

from service.ca_server import this_host_names
from service.errors import ConfigError

COMMAND_PVS = ("CMD", "CONFIG", "TARGET_RUN", "SEED_RUN", "DRY_RUN")
ACCESS_LEVELS = ("NONE", "READ", "WRITE")


class AccessFileError(ConfigError):
    """An access file that cannot be used; the message names the file and the line."""


@dataclass(frozen=True)
class Rule:
    """One RULE of an ASG: whether it grants WRITE, and to which users on which hosts."""

    write: bool
    users: frozenset[str] | None  # None: the rule names no UAG, any user
    hosts: frozenset[str] | None  # lower case; None: the rule names no HAG, any host

    def grants_write(self, host: str | None, user: str | None) -> bool:
        """Whether this rule lets ``user`` on ``host`` write (host names compare without case)."""
        return (
            self.write
            and (self.users is None or user in self.users)
            and (self.hosts is None or (host or "").lower() in self.hosts)
        )


@dataclass(frozen=True)
class AccessRules:
    """The rules of each access security group; ``origin`` says where they came from, for the start log."""

    groups: Mapping[str, tuple[Rule, ...]]
    origin: str

    def may_write(self, pv: str, host: str | None, user: str | None) -> bool:
        """``pv`` is the name without the prefix; only command PVs can ever be written."""
        if pv not in COMMAND_PVS:
            return False
        rules = self.groups.get(pv, self.groups.get("DEFAULT", ()))
        return any(rule.grants_write(host, user) for rule in rules)

    def writers(self) -> dict[str, list[str]]:
        """For each command PV, who may write it, in words (for the start log)."""
        out: dict[str, list[str]] = {}
        for pv in COMMAND_PVS:
            rules = [r for r in self.groups.get(pv, self.groups.get("DEFAULT", ())) if r.write]
            out[pv] = [f"users {_names(r.users)} on hosts {_names(r.hosts)}" for r in rules] or ["nobody"]
        return out


def _names(names: frozenset[str] | None) -> str:
    return "any" if names is None else ",".join(sorted(names)) or "none"


def loopback_only() -> AccessRules:
    """The default without a file: any user on this host may write; nobody elsewhere."""
    return AccessRules({"DEFAULT": (Rule(True, None, this_host_names()),)}, "default: writes from this host only")


def read_only() -> AccessRules:
    """Rules that refuse every write, from any client (``heron serve --read-only``)."""
    return AccessRules({}, "read-only: every PV refuses writes")


def load(path: str | Path) -> AccessRules:
    """The rules of the access file at ``path``; AccessFileError if it cannot be read or parsed."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise AccessFileError(f"access file {path}: {err.strerror}") from None
    return parse(text, path.name)


# --- the parser --------------------------------------------------------------------------------------

_TOKEN = re.compile(r'\s+|#[^\n]*|"(?P<quoted>[^"\n]*)"|(?P<name>[A-Za-z0-9_.:+\-@/]+)|(?P<punct>[(){},])')


@dataclass(frozen=True)
class _Token:
    text: str
    line: int
    is_name: bool


def _tokens(text: str, source: str) -> Iterator[_Token]:
    pos, line = 0, 1
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if m is None:
            raise AccessFileError(f"{source}:{line}: unexpected character {text[pos]!r}")
        if m["quoted"] is not None or m["name"] is not None:
            yield _Token(m["quoted"] if m["quoted"] is not None else m["name"], line, True)
        elif m["punct"] is not None:
            yield _Token(m["punct"], line, False)
        line += m.group().count("\n")
        pos = m.end()


class _Parser:
    def __init__(self, text: str, source: str):
        self.source = source
        self.tokens = list(_tokens(text, source))
        self.i = 0
        self.uags: dict[str, frozenset[str]] = {}
        self.hags: dict[str, frozenset[str]] = {}
        self.asgs: dict[str, tuple[Rule, ...]] = {}

    def error(self, message: str, token: _Token | None = None) -> AccessFileError:
        token = token or self.peek()
        return AccessFileError(f"{self.source}:{token.line}: {message}" if token else f"{self.source}: {message}")

    def peek(self) -> _Token | None:
        return self.tokens[self.i] if self.i < len(self.tokens) else None

    def next(self, what: str) -> _Token:
        token = self.peek()
        if token is None:
            raise self.error(f"the file ends where {what} was expected")
        self.i += 1
        return token

    def expect(self, punct: str) -> None:
        token = self.next(repr(punct))
        if token.is_name or token.text != punct:
            raise self.error(f"expected {punct!r}, found {token.text!r}", token)

    def name(self, what: str) -> _Token:
        token = self.next(what)
        if not token.is_name:
            raise self.error(f"expected {what}, found {token.text!r}", token)
        return token

    def at(self, punct: str) -> bool:
        token = self.peek()
        return token is not None and not token.is_name and token.text == punct

    def names(self, close: str, what: str) -> list[str]:
        """NAME {, NAME} up to ``close`` (consumed); may be empty."""
        out: list[str] = []
        while not self.at(close):
            if out and not self.at(","):
                found = self.next(f"',' or {close!r}")
                raise self.error(f"expected ',' or {close!r} after {out[-1]!r}, found {found.text!r}", found)
            if out:
                self.expect(",")
            out.append(self.name(what).text)
        self.expect(close)
        return out

    def parse(self) -> AccessRules:
        while (token := self.peek()) is not None:
            keyword = self.name("UAG, HAG or ASG")
            kind = keyword.text.upper()
            if kind in ("UAG", "HAG"):
                self.group(kind, keyword)
            elif kind == "ASG":
                self.asg(keyword)
            else:
                raise self.error(f"expected UAG, HAG or ASG, found {keyword.text!r}", token)
        return AccessRules(self.asgs, f"access file {self.source}")

    def group(self, kind: str, keyword: _Token) -> None:
        self.expect("(")
        name = self.name(f"a {kind} name").text
        self.expect(")")
        table = self.uags if kind == "UAG" else self.hags
        if name in table:
            raise self.error(f"{kind}({name}) is defined twice", keyword)
        self.expect("{")
        members = self.names("}", "a user name" if kind == "UAG" else "a host name")
        table[name] = frozenset(m.lower() for m in members) if kind == "HAG" else frozenset(members)

    def asg(self, keyword: _Token) -> None:
        self.expect("(")
        name = self.name("an ASG name").text
        self.expect(")")
        if name not in ("DEFAULT", *COMMAND_PVS):
            raise self.error(f"ASG({name}): Heron's groups are DEFAULT and the command PVs {', '.join(COMMAND_PVS)}",
                             keyword)
        if name in self.asgs:
            raise self.error(f"ASG({name}) is defined twice", keyword)
        self.expect("{")
        rules: list[Rule] = []
        while not self.at("}"):
            token = self.name("RULE")
            if token.text.upper() != "RULE":
                raise self.error(_unsupported(token.text) or f"expected RULE, found {token.text!r}", token)
            rules.append(self.rule())
        self.expect("}")
        self.asgs[name] = tuple(rules)

    def rule(self) -> Rule:
        self.expect("(")
        level = self.name("an access level (0 or 1)")
        if not level.text.isdigit():
            raise self.error(f"RULE: the level must be a number, not {level.text!r}", level)
        self.expect(",")
        access = self.name("NONE, READ or WRITE")
        if access.text.upper() not in ACCESS_LEVELS:
            raise self.error(f"RULE: access must be NONE, READ or WRITE, not {access.text!r}", access)
        if self.at(","):
            self.expect(",")
            trap = self.name("TRAPWRITE or NOTRAPWRITE")
            if trap.text.upper() not in ("TRAPWRITE", "NOTRAPWRITE"):
                raise self.error(f"RULE: expected TRAPWRITE or NOTRAPWRITE, not {trap.text!r}", trap)
        self.expect(")")
        users: set[str] | None = None
        hosts: set[str] | None = None
        if self.at("{"):
            self.expect("{")
            while not self.at("}"):
                token = self.name("UAG or HAG")
                kind = token.text.upper()
                if kind not in ("UAG", "HAG"):
                    raise self.error(_unsupported(token.text) or f"expected UAG or HAG, found {token.text!r}", token)
                self.expect("(")
                table = self.uags if kind == "UAG" else self.hags
                for group in self.names(")", f"a {kind} name"):
                    if group not in table:
                        raise self.error(f"{kind}({group}) is not defined (define it above the ASG)", token)
                    if kind == "UAG":
                        users = (users or set()) | table[group]
                    else:
                        hosts = (hosts or set()) | table[group]
            self.expect("}")
        return Rule(
            write=access.text.upper() == "WRITE",
            users=None if users is None else frozenset(users),
            hosts=None if hosts is None else frozenset(hosts),
        )


def _unsupported(keyword: str) -> str | None:
    if re.fullmatch(r"(?i)INP[A-L]|CALC", keyword):
        return f"{keyword}: not supported (Heron's rules do not depend on PV values)"
    return None


def parse(text: str, source: str = "<access>") -> AccessRules:
    """Parse an access file's text; ``source`` names it in errors (``heron.acf:7: ...``)."""
    return _Parser(text, source).parse()
