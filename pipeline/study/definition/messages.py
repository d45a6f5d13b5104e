"""One-line messages from pydantic's validation errors: the dotted key as written in the study
file (``disorder[0].distribution.high``), what is wrong, and the allowed keys or range.

Used by :func:`pipeline.study.definition.config.study_error` with the study's root model and the
tags of
its discriminated unions (which pydantic puts in error locations and a user never writes).
"""

from __future__ import annotations

import re
from collections.abc import Mapping

import pydantic
from pydantic import BaseModel
from pydantic_core import ErrorDetails

__all__ = ["dotted", "error_text"]


def dotted(loc: tuple[int | str, ...] | list[int | str]) -> str:
    """('disorder', 0, 'distribution', 'high') -> 'disorder[0].distribution.high'.

    Parameters
    ----------
    loc : tuple or list of int or str
        A pydantic error location: keys and list indices.

    Returns
    -------
    str
        The dotted path, ``"<study>"`` for an empty location.
    """
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "<study>"


def _allowed_keys(loc: tuple[int | str, ...], root: type[BaseModel],
                  tagged: Mapping[str, type[BaseModel]]) -> list[str] | None:
    """Field names of the model at ``loc`` (tags included), for 'unknown key' messages."""
    cls: type[BaseModel] | None = root
    for part in loc:
        if isinstance(part, int):
            continue
        if part in tagged:
            cls = tagged[part]
            continue
        if cls is None:
            return None
        field = cls.model_fields.get(part)
        if field is None:
            return None
        cls = _model_in(field.annotation)
    return None if cls is None else list(cls.model_fields)


def _model_in(annotation: object) -> type[BaseModel] | None:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in getattr(annotation, "__args__", ()) or ():
        found = _model_in(arg)
        if found is not None:
            return found
    return None


def _message(err: ErrorDetails, root: type[BaseModel],
             tagged: Mapping[str, type[BaseModel]]) -> str:
    loc = tuple(p for p in err["loc"] if p not in tagged)
    raw = tuple(err["loc"])
    kind, msg, ctx = err["type"], err["msg"], err.get("ctx") or {}
    if kind == "extra_forbidden":
        allowed = _allowed_keys(raw[:-1], root, tagged)
        hint = f" (allowed: {', '.join(allowed)})" if allowed else ""
        return f"{dotted(loc)}: unknown key{hint}"
    if kind == "missing":
        return f"{dotted(loc)}: required key is missing"
    if kind == "union_tag_invalid":
        key = ctx.get("discriminator", "").strip("'")
        return (f"{dotted(loc + (key,))}: {ctx.get('tag')!r} is not one of "
                f"{ctx.get('expected_tags')}")
    if kind == "union_tag_not_found":
        key = ctx.get("discriminator", "").strip("'")
        return f"{dotted(loc + (key,))}: required key is missing"
    if kind == "value_error":
        text = str(ctx.get("error", msg))
        m = re.match(r"^([A-Za-z_]\w*): (.*)$", text)
        if m and m.group(1) in (_allowed_keys(raw, root, tagged) or ()):
            return f"{dotted(loc + (m.group(1),))}: {m.group(2)}"
        return f"{dotted(loc)}: {text}"
    got = err.get("input")
    shown = "" if isinstance(got, dict | list) else f" (got {got!r})"
    return f"{dotted(loc)}: {msg}{shown}"


_BRANCH = re.compile(r"^(float|int|str|bool|tuple\[.*\]|list\[.*\])$")


def _one_branch(errors: list[ErrorDetails]) -> list[ErrorDetails]:
    """Errors of a plain union (``float | tuple[float, ...]``) come once per branch, under a
    loc label naming the branch: keep the branch of the kind the user gave (sequence or
    scalar) and drop the labels, so the key reads as written in the study file."""
    seq_prefixes = set()
    for e in errors:
        loc = tuple(e["loc"])
        for i, part in enumerate(loc):
            if isinstance(part, str) and _BRANCH.match(part):
                given_seq = len(loc) > i + 1 or isinstance(e.get("input"), list | tuple)
                if given_seq and "[" in part:
                    seq_prefixes.add(loc[:i])
                break
    out = []
    for e in errors:
        loc = tuple(e["loc"])
        branch = next((i for i, p in enumerate(loc)
                       if isinstance(p, str) and _BRANCH.match(p)), None)
        if branch is not None:
            if ("[" in str(loc[branch])) != (loc[:branch] in seq_prefixes):
                continue
            e = {**e, "loc": loc[:branch] + loc[branch + 1:]}
        out.append(e)
    return out or errors


def error_text(exc: pydantic.ValidationError, root: type[BaseModel],
               tagged: Mapping[str, type[BaseModel]]) -> str:
    """Every failing key of ``exc`` in one text (first: the first key).

    Parameters
    ----------
    exc : pydantic.ValidationError
        The validation error (of a plain union, only the branch of the kind given is reported).
    root : type of pydantic.BaseModel
        The model validated (the study), for the allowed keys of unknown-key messages.
    tagged : mapping of str to type of pydantic.BaseModel
        The tags of the discriminated unions and the model each selects; they are dropped from
        the printed keys.

    Returns
    -------
    str
        The messages joined by "; ", duplicates dropped.
    """
    errors = _one_branch(list(exc.errors()))
    return "; ".join(dict.fromkeys(_message(e, root, tagged) for e in errors))
