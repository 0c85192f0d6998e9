"""MkDocs hook: the reference pages are generated at build time from the code they describe.

A page holds a marker (an HTML comment) where its generated part goes:

- ``<!-- heron:config -->``: every run-config field, from the pydantic models (`service.config.RunConfig`
  and the models it holds), with its type, default and description;
- ``<!-- heron:cli -->``: every `heron` command, sub-command and flag, from the argparse parsers;
- ``<!-- heron:pvs -->``: every run-control PV, from the caproto declarations (`RunControl`);
- ``<!-- heron:results -->``: each committed campaign's table and figure (benchmarks/results).

So a reference cannot go stale: a new field, flag or PV appears in the next build.
"""

from __future__ import annotations

import argparse
import enum
import types
import typing
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from mkdocs.structure.files import File, Files
from pydantic import BaseModel
from pydantic_core import PydanticUndefined

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "benchmarks" / "results"


# --- run config ---------------------------------------------------------------------------------


def _models_in(annotation: Any) -> Iterator[type[BaseModel]]:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        yield annotation
    for arg in typing.get_args(annotation):
        yield from _models_in(arg)


def _type(annotation: Any) -> str:
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin is typing.Annotated:
        return _type(args[0])
    if origin is typing.Literal:
        return " \\| ".join(f'`"{a}"`' if isinstance(a, str) else f"`{a}`" for a in args)
    if origin in (typing.Union, types.UnionType):
        return " \\| ".join(_type(a) for a in args)
    if annotation is type(None):
        return "`null`"
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return f"[{annotation.__name__}](#{annotation.__name__.lower()})"
    if origin is not None:
        inner = ", ".join(_type(a) for a in args if a is not Ellipsis)
        return f"{getattr(origin, '__name__', str(origin))}[{inner}]"
    return f"`{getattr(annotation, '__name__', str(annotation))}`"


def _default(field: Any) -> str:
    if field.default is PydanticUndefined and field.default_factory is None:
        return "required"
    value = field.default_factory() if field.default_factory is not None else field.default
    if isinstance(value, BaseModel):  # a section of its own: name its form, its fields say the rest
        return f"`{{kind: {value.kind}}}`" if "kind" in type(value).model_fields else "its fields' defaults"
    if isinstance(value, enum.Enum):
        value = value.value
    return f"`{value!r}`".replace("|", "\\|")


def config_reference() -> str:
    from service.config import RunConfig

    seen: list[type[BaseModel]] = []
    queue: list[type[BaseModel]] = [RunConfig]
    while queue:
        model = queue.pop(0)
        if model in seen:
            continue
        seen.append(model)
        for field in model.model_fields.values():
            queue.extend(m for m in _models_in(field.annotation) if m not in seen)
    lines: list[str] = []
    for model in seen:
        doc = (model.__doc__ or "").strip()
        lines += [f"### {model.__name__}", ""]
        if doc and not doc.startswith(("Usage docs", "!!!")):
            lines += [" ".join(doc.split()), ""]
        lines += ["| field | type | default | description |", "|---|---|---|---|"]
        for name, field in model.model_fields.items():
            description = (field.description or ("selects this form" if name == "kind" else "")).replace("|", "\\|")
            lines.append(f"| `{name}` | {_type(field.annotation)} | {_default(field)} | {description} |")
        lines.append("")
    return "\n".join(lines)


# --- command line -------------------------------------------------------------------------------


_BAR = " \\| "  # a | inside a table cell


def _flags(parser: argparse.ArgumentParser) -> list[str]:
    lines = ["| argument | default | help |", "|---|---|---|"]
    for action in parser._actions:
        if isinstance(action, (argparse._HelpAction, argparse._SubParsersAction, argparse._VersionAction)):
            continue
        if action.help == argparse.SUPPRESS or (action.default is argparse.SUPPRESS and action.help is None):
            continue  # the common logging flags, given once on the page
        name = ", ".join(action.option_strings) or action.dest
        if action.choices and not action.option_strings:
            name = f"{action.dest} ({_BAR.join(map(str, action.choices))})"
        unset = action.default is None or action.default is argparse.SUPPRESS or action.default is False
        default = "" if unset or action.required else f"`{action.default}`"
        help_text = (action.help or "").replace("|", "\\|").replace("%(default)s", str(action.default))
        lines.append(f"| `{name}` | {default} | {help_text} |")
    return lines


def _commands(parser: argparse.ArgumentParser, prog: str, depth: int) -> list[str]:
    lines = [f"{'#' * depth} `{prog}`", ""]
    if parser.description:
        lines += [parser.description, ""]
    lines += ["```", parser.format_usage().strip(), "```", ""]
    if parser.epilog:
        lines += [parser.epilog.replace("example: ", "Example: `") + "`", ""]
    lines += [*_flags(parser), ""]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                lines += _commands(sub, f"{prog} {name}", min(depth + 1, 4))
    return lines


def cli_reference() -> str:
    from service.cli import COMMANDS, build_parser

    lines: list[str] = []
    for name in COMMANDS:
        parser = build_parser([name])
        (sub,) = (a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        lines += _commands(sub.choices[name], f"heron {name}", 2)
    return "\n".join(lines)


# --- run-control PVs ----------------------------------------------------------------------------


def pv_reference() -> str:
    from caproto import ChannelType

    from service.daemon.server import RunControl

    lines = ["| PV | record | type | access | description |", "|---|---|---|---|---|"]
    for prop in RunControl._pvs_.values():
        spec = prop.pvspec
        dtype = spec.dtype
        if spec.record == "lsi":
            kind = f"long string (≤ {spec.max_length - 1} characters)"
        elif isinstance(dtype, ChannelType):
            kind = {ChannelType.ENUM: "enum", ChannelType.STRING: "string"}.get(dtype, dtype.name.lower())
        elif dtype is None:
            kind = "string" if isinstance(spec.value, str) else type(spec.value).__name__
        else:
            kind = getattr(dtype, "__name__", str(dtype))
        if spec.max_length and spec.record != "lsi":
            kind = f"{kind}[{spec.max_length}]"
        access = "read" if spec.read_only else "read, write (access rules)"
        lines.append(f"| `$(P){spec.name}` | {spec.record or ''} | {kind} | {access} | {spec.doc or ''} |")
    return "\n".join(lines)


# --- campaign results ---------------------------------------------------------------------------


def _result_folders() -> list[Path]:
    return sorted(p for p in RESULTS.iterdir() if p.is_dir() and (p / "table.md").is_file())


def results_reference() -> str:
    lines: list[str] = []
    for folder in _result_folders():
        table = (folder / "table.md").read_text()
        # the table's own title becomes this page's section; its deeper headings move down one level
        body = "\n".join(("#" + line) if line.startswith("#") else line for line in table.splitlines())
        lines += [body.replace("`best_seen.png`", "the figure below"), ""]
        for png in sorted(folder.glob("*.png")):
            lines += [f"![{folder.name}: {png.stem}](results/{folder.name}/{png.name})", ""]
        lines += [f"Files: `benchmarks/results/{folder.name}/`.", ""]
    return "\n".join(lines)


# --- the hooks ----------------------------------------------------------------------------------

MARKERS = {"<!-- heron:config -->": config_reference, "<!-- heron:cli -->": cli_reference,
           "<!-- heron:pvs -->": pv_reference, "<!-- heron:results -->": results_reference}


def on_files(files: Files, config: Any) -> Files:
    """Every committed figure of benchmarks/results, served under results/ (the guides show some)."""
    for png in sorted(RESULTS.rglob("*.png")):
        uri = f"results/{png.relative_to(RESULTS).as_posix()}"
        files.append(File.generated(config, uri, abs_src_path=str(png)))
    return files


def on_page_markdown(markdown: str, page: Any, config: Any, files: Files) -> str:
    for marker, generate in MARKERS.items():
        if marker in markdown:
            markdown = markdown.replace(marker, generate())
    return markdown
