"""The generated pages of the user guide: the config reference from the pydantic models and the
command-line reference from the parsers, so that neither can drift from the code (the guide's
build, mkdocs.yml's hook tools/docs_hooks.py, calls them)."""

from __future__ import annotations

import argparse
import typing
from typing import Any

from pydantic import BaseModel

__all__ = ["config_reference", "cli_reference"]


def _type(annotation: Any) -> str:
    text = getattr(annotation, "__name__", None) if not typing.get_args(annotation) else None
    text = text or str(annotation).replace("typing.", "")
    return text.replace("lstmac.", "").replace("|", "or").replace("NoneType", "None")


def _default(field: Any) -> str:
    if field.is_required():
        return "required"
    if field.default_factory is not None:
        try:
            return f"`{field.default_factory()!r}`"
        except TypeError:
            return "(computed)"
    return f"`{field.default!r}`"


def _cell(text: str) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def _models(model: Any, prefix: str, out: list[tuple[str, type[BaseModel]]]) -> None:
    model = model if isinstance(model, type) else type(model)
    out.append((prefix, model))
    for name, field in model.model_fields.items():
        for arg in (field.annotation, *typing.get_args(field.annotation)):
            if isinstance(arg, type) and issubclass(arg, BaseModel) and arg is not model:
                _models(arg, f"{prefix}.{name}" if prefix else name, out)


def config_reference() -> str:
    """Markdown: every table and key of a config file, with its type, default and description."""
    from lstmac.config.schema import Config
    from lstmac.controllers.registry import config_for, kinds

    tables: list[tuple[str, type[BaseModel]]] = []
    _models(Config, "", tables)
    for kind in kinds():
        model = config_for(kind)
        if model is not None:
            _models(model, f"controller.{kind}", tables)
    seen = set()
    lines = [
        "# Config reference",
        "",
        "Generated from the pydantic models (`lstmac.config.schema.Config`, the controllers' config models and "
        "`lstmac.config.training.TrainConfig`) when the guide is built: every key a config file may set, its "
        "type, its default and what it means. Unknown keys are errors; values are SI (radians). "
        "See [Configuration files](../configuration.md) for how the layers merge.",
        "",
    ]
    for prefix, model in tables:
        if prefix in seen:
            continue
        seen.add(prefix)
        model = model if isinstance(model, type) else type(model)
        lines += [f"## `[{prefix}]`" if prefix else "## Top level", ""]
        doc = (model.__doc__ or "").strip().split("\n\n")[0]
        if doc and not doc.startswith("!!!"):
            lines += [_cell(doc), ""]
        lines += ["| key | type | default | description |", "| --- | --- | --- | --- |"]
        for name, field in model.model_fields.items():
            sub = next(
                (
                    a
                    for a in (field.annotation, *typing.get_args(field.annotation))
                    if isinstance(a, type) and issubclass(a, BaseModel)
                ),
                None,
            )
            if sub is not None:
                key = f"{prefix}.{name}" if prefix else name
                lines.append(
                    f"| `{field.alias or name}` | table | the table `[{key}]` below | "
                    f"{_cell(field.description or '')} |"
                )
                continue
            lines.append(
                f"| `{field.alias or name}` | {_cell(_type(field.annotation))} | {_cell(_default(field))} | "
                f"{_cell(field.description or '')} |"
            )
        lines.append("")
    return "\n".join(lines)


def cli_reference() -> str:
    """Markdown: every command of ``lstmac`` with its description and options."""
    from lstmac.cli import build_parser

    parser = build_parser()
    lines = [
        "# Command-line reference",
        "",
        "Generated from the parsers of `lstmac.cli` when the guide is built. Every command also takes "
        "`--debug` (the traceback of an error). Exit status: 0 done, 2 a user error (one line on stderr), "
        "1 an internal error, 130 interrupted.",
        "",
    ]
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    done = set()
    for name, p in sub.choices.items():
        if id(p) in done:
            continue
        done.add(id(p))
        lines += [
            f"## `lstmac {name}`",
            "",
            _cell(p.description or ""),
            "",
            "```text",
            p.format_usage().strip(),
            "```",
            "",
            "| option | meaning |",
            "| --- | --- |",
        ]
        for act in p._actions:
            if isinstance(act, argparse._HelpAction) or act.dest == "debug":
                continue
            flags = ", ".join(act.option_strings) or act.dest
            meta = "" if act.nargs == 0 else f" {act.metavar or act.dest.upper()}" if act.option_strings else ""
            extra = f" (choices: {', '.join(map(str, act.choices))})" if act.choices else ""
            lines.append(f"| `{flags}{meta}` | {_cell(act.help or '')}{_cell(extra) and ' ' + _cell(extra)} |")
        lines.append("")
    return "\n".join(lines)
