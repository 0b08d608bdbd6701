"""The runs table's search: a small, strict filter and ordering language over a record list, like MLflow's
``search_runs`` (docs/api.md, "Search"): ``GET /api/v1/experiments?filter=metrics.itae < 1 and
params.planner.population = 48&order_by=metrics.itae ASC``.

Grammar (keywords case-insensitive)::

    filter   := clause ("and" clause)*
    clause   := field op value | field "is" ["not"] "null"
    op       := "=" | "!=" | "<" | "<=" | ">" | ">=" | "like" | "ilike"
    value    := number | 'text' | "text" | true | false
    order_by := field ["asc" | "desc"] ("," field ["asc" | "desc"])*
    field    := "params." key ("." key)* | "metrics." key ("." key)* | "attributes." name | "tags"
    key      := [A-Za-z0-9_:+-]+ | `any text without backticks or quotes`

- ``params.a.b`` is the value at that path of the recorded parameters (the spec as JSON, nested); ``metrics.a.b``
  the summary metric named ``a.b`` (metric names may hold dots), else the nested path ``a`` → ``b``. Values
  keep their JSON types: numbers compare as numbers, strings as strings (quoted in the filter).
- ``attributes.<name>``: a column of the record (:func:`attributes`): ``id``, ``name``, ``status``,
  ``created_at`` …, ``kind`` for models, ``plant``/``model_id`` for experiments, ``pipeline_id`` (the parent
  pipeline) and, for models, ``sweep_id`` (the job id of the sweep that made a trial).
- ``tags``: ``=``/``!=`` whether the record carries that tag; ``like``/``ilike`` whether any tag matches.
- ``like`` is case-sensitive, ``ilike`` is not (ASCII); ``%`` matches any run of characters, ``_`` one.
- A record without a value at a field never matches a comparison (only ``is null``).

The parser builds an AST (:class:`Clause`, :class:`Field`); :func:`where` and :func:`order` turn it into
SQLAlchemy expressions whose every value and JSON path is a bound parameter, so no filter text ever reaches the
SQL. A ``params.*``/``metrics.*`` field no record of the type carries is refused (a typo answers 422, not an
empty page), as is every syntax error, each naming ``query.filter`` (or ``query.order_by``) and the character
position (1-based).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import ColumnElement, Text, and_, case, cast, exists, func, literal, not_, or_, select
from sqlalchemy.orm import Session

from app.api.errors import ApiError
from app.db.engine import NATURAL
from app.db.models import STATUSES

#: Longest filter / order_by accepted (characters), most clauses and order keys, deepest path.
MAX_FILTER = 2000
MAX_CLAUSES = 32
MAX_ORDER = 5
MAX_DEPTH = 16
OPS = ("=", "!=", "<", "<=", ">", ">=", "like", "ilike")
#: Columns every record type has, as ``attributes.<name>`` → kind of value.
COMMON = {
    "id": "int",
    "name": "str",
    "status": "status",
    "created_at": "time",
    "started_at": "time",
    "finished_at": "time",
    "seed": "int",
    "origin": "str",
    "job_id": "int",
    "notes": "str",
    "error": "str",
}
PER_TYPE = {
    "dataset": {
        "plant": "str",
        "runs": "int",
        "duration_s": "num",
        "content_hash": "str",
        "pipeline_id": "int",
    },
    "model": {
        "kind": "str",
        "dataset_id": "int",
        "base_model_id": "int",
        "pipeline_id": "int",
        "sweep_id": "int",
    },
    "experiment": {"plant": "str", "model_id": "int", "pipeline_id": "int"},
    "pipeline": {"preset": "str"},
}
FILTER_HELP = (
    "Search: clauses joined by 'and', e.g. metrics.itae < 1 and params.planner.population = 48; fields "
    "params.<path>, metrics.<name>, attributes.<column>, tags; operators = != < <= > >= like ilike, is [not] null"
)
ORDER_HELP = "Comma-separated fields, each optionally ASC or DESC, e.g. metrics.itae ASC (before `sort`)"

_TOKEN = re.compile(
    r"""(?P<ws>\s+)
      |(?P<num>[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?(?![A-Za-z0-9_.]))
      |(?P<str>'[^'\\]*'|"[^"\\]*")
      |(?P<op><=|>=|!=|<>|==|=|<|>)
      |(?P<comma>,)
      |(?P<ident>(?:[A-Za-z0-9_:+\-]+|`[^`"'\\\x00-\x1f]+`)(?:\.(?:[A-Za-z0-9_:+\-]+|`[^`"'\\\x00-\x1f]+`))*)
    """,
    re.X,
)


class SearchError(ValueError):
    """A filter or order_by that cannot be used; ``pos`` is the 1-based character where it goes wrong."""

    def __init__(self, message: str, pos: int) -> None:
        super().__init__(message)
        self.message = message
        self.pos = pos


@dataclass(frozen=True)
class Token:
    kind: str  # num, str, op, comma, ident, end
    text: str
    pos: int  # 1-based


@dataclass(frozen=True)
class Field:
    """``params``/``metrics`` with a key path, ``attributes`` with one column name, or ``tags``."""

    scope: str
    path: tuple[str, ...]
    pos: int

    @property
    def text(self) -> str:
        return ".".join((self.scope, *self.path))


@dataclass(frozen=True)
class Clause:
    field: Field
    op: str  # one of OPS, or "is null" / "is not null"
    value: Any
    pos: int
    value_pos: int = 0


@dataclass(frozen=True)
class OrderKey:
    field: Field
    descending: bool


def tokenize(text: str) -> list[Token]:
    out: list[Token] = []
    i = 0
    while i < len(text):
        m = _TOKEN.match(text, i)
        if m is None or m.end() == i:
            raise SearchError(f"unexpected character {text[i]!r}", i + 1)
        kind = m.lastgroup or ""
        if kind != "ws":
            out.append(Token(kind, m.group(), i + 1))
        i = m.end()
    out.append(Token("end", "", len(text) + 1))
    return out


def _field(tok: Token, allow_tags: bool = True) -> Field:
    if tok.kind != "ident":
        got = "the end" if tok.kind == "end" else repr(tok.text)
        raise SearchError(f"expected a field (params.…, metrics.…, attributes.…, tags), got {got}", tok.pos)
    parts = [p[1:-1] if p.startswith("`") else p for p in _split(tok.text)]
    scope = parts[0].lower()
    rest = tuple(parts[1:])
    if scope in ("param", "parameter", "parameters"):
        scope = "params"
    elif scope == "metric":
        scope = "metrics"
    elif scope in ("attribute", "attr"):
        scope = "attributes"
    elif scope == "tag":
        scope = "tags"
    if scope in ("params", "metrics"):
        if not rest:
            raise SearchError(f"{scope} needs a name: {scope}.<name>", tok.pos)
        if len(rest) > MAX_DEPTH or any(len(p) > 64 for p in rest):
            raise SearchError(
                f"{tok.text!r} is too long (at most {MAX_DEPTH} keys of 64 characters)", tok.pos
            )
        return Field(scope, rest, tok.pos)
    if scope == "attributes":
        if len(rest) != 1:
            raise SearchError("attributes needs one column name: attributes.<name>", tok.pos)
        return Field(scope, (rest[0].lower(),), tok.pos)
    if scope == "tags" and not rest and allow_tags:
        return Field("tags", (), tok.pos)
    raise SearchError(
        f"unknown field {tok.text!r}: use params.<path>, metrics.<name>, attributes.<column> or tags", tok.pos
    )


def _split(ident: str) -> list[str]:
    """``a.`b.c`.d`` → ``["a", "`b.c`", "d"]`` (dots inside backticks do not split)."""
    return re.findall(r"`[^`]*`|[^.`]+", ident)


def _value(tok: Token) -> Any:
    if tok.kind == "num":
        f = float(tok.text)
        if f != f or f in (float("inf"), float("-inf")):
            raise SearchError(f"{tok.text} is not a finite number", tok.pos)
        return int(tok.text) if re.fullmatch(r"[-+]?\d+", tok.text) else f
    if tok.kind == "str":
        return tok.text[1:-1]
    if tok.kind == "ident" and tok.text.lower() in ("true", "false"):
        return tok.text.lower() == "true"
    got = "the end" if tok.kind == "end" else repr(tok.text)
    raise SearchError(f"expected a value (a number, 'text', true or false), got {got}", tok.pos)


def parse_filter(text: str) -> list[Clause]:
    """The clauses of ``text`` (all must hold); :class:`SearchError` for anything but the grammar above."""
    if len(text) > MAX_FILTER:
        raise SearchError(f"longer than {MAX_FILTER} characters", MAX_FILTER + 1)
    toks = tokenize(text)
    if toks[0].kind == "end":
        return []
    clauses: list[Clause] = []
    i = 0
    while True:
        ftok = toks[i]
        field = _field(ftok)
        op_tok = toks[i + 1]
        word = op_tok.text.lower() if op_tok.kind == "ident" else ""
        if word == "is":
            j = i + 2
            negated = toks[j].kind == "ident" and toks[j].text.lower() == "not"
            j += 1 if negated else 0
            if not (toks[j].kind == "ident" and toks[j].text.lower() == "null"):
                raise SearchError("expected 'null' or 'not null' after 'is'", toks[j].pos)
            clauses.append(Clause(field, "is not null" if negated else "is null", None, ftok.pos))
            i = j + 1
        else:
            if op_tok.kind == "op":
                op = {"==": "=", "<>": "!="}.get(op_tok.text, op_tok.text)
            elif word in ("like", "ilike"):
                op = word
            else:
                got = "the end" if op_tok.kind == "end" else repr(op_tok.text)
                raise SearchError(
                    f"expected an operator (= != < <= > >= like ilike, is null) after {field.text!r}, got {got}",
                    op_tok.pos,
                )
            vtok = toks[i + 2]
            value = _value(vtok)
            _check_clause(field, op, value, vtok.pos)
            clauses.append(Clause(field, op, value, ftok.pos, vtok.pos))
            i += 3
        if len(clauses) > MAX_CLAUSES:
            raise SearchError(f"more than {MAX_CLAUSES} clauses", ftok.pos)
        nxt = toks[i]
        if nxt.kind == "end":
            return clauses
        if nxt.kind == "ident" and nxt.text.lower() == "and":
            i += 1
            continue
        if nxt.kind == "ident" and nxt.text.lower() == "or":
            raise SearchError("'or' is not supported: clauses are joined by 'and'", nxt.pos)
        raise SearchError(f"expected 'and' or the end, got {nxt.text!r}", nxt.pos)


def _check_clause(field: Field, op: str, value: Any, pos: int) -> None:
    if op in ("like", "ilike") and not isinstance(value, str):
        raise SearchError(f"{op} needs a quoted pattern ('%…%')", pos)
    if field.scope == "metrics" and (isinstance(value, bool) or not isinstance(value, int | float)):
        raise SearchError(f"metrics are numbers: compare {field.text} with a number", pos)
    if field.scope == "tags":
        if op not in ("=", "!=", "like", "ilike"):
            raise SearchError("tags take = != like ilike", pos)
        if not isinstance(value, str):
            raise SearchError("a tag is text: quote it ('paper')", pos)


def parse_order(text: str) -> list[OrderKey]:
    """``field [asc|desc], …`` (ascending by default)."""
    if len(text) > 400:
        raise SearchError("longer than 400 characters", 401)
    toks = tokenize(text)
    keys: list[OrderKey] = []
    i = 0
    if toks[0].kind == "end":
        return keys
    while True:
        field = _field(toks[i], allow_tags=False)
        i += 1
        desc = False
        if toks[i].kind == "ident" and toks[i].text.lower() in ("asc", "desc"):
            desc = toks[i].text.lower() == "desc"
            i += 1
        keys.append(OrderKey(field, desc))
        if len(keys) > MAX_ORDER:
            raise SearchError(f"more than {MAX_ORDER} keys", toks[i - 1].pos)
        if toks[i].kind == "end":
            return keys
        if toks[i].kind != "comma":
            raise SearchError(f"expected ASC, DESC, ',' or the end, got {toks[i].text!r}", toks[i].pos)
        i += 1


# ------------------------------------------------------------------------------------------------ to SQL


def attributes(record_type: str) -> dict[str, str]:
    """``attributes.<name>`` of ``record_type`` → kind of value (int, num, str, time, status)."""
    return {**COMMON, **PER_TYPE.get(record_type, {})}


def _json_path(keys: tuple[str, ...]) -> str:
    # keys hold no quote, backslash or control character (the tokenizer's key pattern): safe to quote
    return "$" + "".join(f'."{k}"' for k in keys)


def _sweep_id(cls: Any) -> Any:
    """The sweep job of a trial model: its ``job_id`` when it carries the tag ``sweep-job-<job_id>``."""
    tags = func.json_each(cls.tags).table_valued("value").alias("sweep_tags")
    name = literal("sweep-job-") + cast(cls.job_id, Text)
    tagged = exists(select(literal(1)).select_from(tags).where(tags.c.value == name))
    return case((and_(cls.job_id.is_not(None), tagged), cls.job_id), else_=None)


def expression(cls: Any, field: Field) -> Any:
    """The SQL value of ``field`` on a row of ``cls`` (every JSON path a bound parameter)."""
    if field.scope == "params":
        return func.json_extract(cls.params, _json_path(field.path))
    if field.scope == "metrics":
        flat = func.json_extract(cls.metrics, _json_path((".".join(field.path),)))
        if len(field.path) == 1:
            return flat
        return func.coalesce(flat, func.json_extract(cls.metrics, _json_path(field.path)))
    if field.scope == "attributes":
        name = field.path[0]
        known = attributes(cls.record_type)
        if name not in known:
            raise SearchError(
                f"unknown attribute {name!r} of {_a(cls.record_type)}: one of {', '.join(sorted(known))}",
                field.pos,
            )
        if name == "sweep_id":
            return _sweep_id(cls)
        return getattr(cls, name)
    raise SearchError(f"{field.text} cannot be ordered by", field.pos)


def _a(word: str) -> str:
    return f"an {word}" if word[0] in "aeiou" else f"a {word}"


def _like_to_glob(pattern: str) -> str:
    """A LIKE pattern as a (case-sensitive) GLOB: ``%`` → ``*``, ``_`` → ``?``, GLOB's own specials literal."""
    special = {"*": "[*]", "?": "[?]", "[": "[[]"}
    return "".join("*" if c == "%" else "?" if c == "_" else special.get(c, c) for c in pattern)


def _compare(col: Any, op: str, value: Any) -> Any:
    if op == "is null":
        return col.is_(None)
    if op == "is not null":
        return col.is_not(None)
    if op == "like":
        return col.op("GLOB")(_like_to_glob(value))
    if op == "ilike":
        return col.op("LIKE")(value)  # SQLite's LIKE ignores ASCII case
    return {
        "=": col.__eq__,
        "!=": col.__ne__,
        "<": col.__lt__,
        "<=": col.__le__,
        ">": col.__gt__,
        ">=": col.__ge__,
    }[op](value)


def _attribute_value(cls: Any, clause: Clause) -> Any:
    kind = attributes(cls.record_type).get(clause.field.path[0], "str")
    v = clause.value
    if clause.op in ("is null", "is not null", "like", "ilike"):
        return v
    if kind == "status":
        if v not in STATUSES:
            raise SearchError(f"status is one of {', '.join(STATUSES)}, not {v!r}", clause.value_pos)
    elif kind == "time":
        if not isinstance(v, str):
            raise SearchError("a time is quoted ISO 8601 text, e.g. '2026-12-01T10:00:00Z'", clause.value_pos)
        try:
            d = datetime.fromisoformat(v.replace("Z", "+00:00"))
        except ValueError:
            raise SearchError(f"{v!r} is not an ISO 8601 time", clause.value_pos) from None
        return d.astimezone(UTC).replace(tzinfo=None) if d.tzinfo else d
    elif kind in ("int", "num"):
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise SearchError(f"attributes.{clause.field.path[0]} is a number", clause.value_pos)
    elif kind == "str" and not isinstance(v, str):
        raise SearchError(f"attributes.{clause.field.path[0]} is text: quote the value", clause.value_pos)
    return v


def _tag_clause(cls: Any, clause: Clause) -> Any:
    tags = func.json_each(cls.tags).table_valued("value").alias("search_tags")
    op = "=" if clause.op == "!=" else clause.op
    match = exists(select(literal(1)).select_from(tags).where(_compare(tags.c.value, op, clause.value)))
    return not_(match) if clause.op == "!=" else match


def _check_known(session: Session, cls: Any, field: Field, param: str) -> None:
    """A params/metrics field that no record of this type carries is a typo: refuse it."""
    if field.scope not in ("params", "metrics"):
        return
    column = cls.params if field.scope == "params" else cls.metrics
    paths = [field.path] if field.scope == "params" else [(".".join(field.path),), field.path]
    present = [func.json_type(column, _json_path(p)).is_not(None) for p in dict.fromkeys(paths)]
    if session.scalar(select(literal(1)).select_from(cls).where(or_(*present)).limit(1)) is None:
        raise SearchError(f"no {cls.record_type} has {field.text} (a typo?)", field.pos)


def _problem(param: str, exc: SearchError) -> ApiError:
    return ApiError(422, f"at character {exc.pos}: {exc.message}", field=f"query.{param}")


def where(session: Session, cls: Any, text: str) -> list[Any]:
    """WHERE clauses of the filter ``text`` for rows of ``cls``; :class:`ApiError` 422 naming ``query.filter``."""
    try:
        out: list[ColumnElement[bool]] = []
        for clause in parse_filter(text):
            if clause.field.scope == "tags":
                out.append(_tag_clause(cls, clause))
                continue
            col = expression(cls, clause.field)
            value = _attribute_value(cls, clause) if clause.field.scope == "attributes" else clause.value
            _check_known(session, cls, clause.field, "filter")
            if isinstance(value, bool) and clause.field.scope != "attributes":
                value = 1 if value else 0  # JSON true/false read back as 1/0
            out.append(_compare(col, clause.op, value))
        return out
    except SearchError as exc:
        raise _problem("filter", exc) from None


def order(session: Session, cls: Any, text: str) -> list[Any]:
    """ORDER BY clauses of ``text`` (records without the value last in either direction; names in natural
    order: digit runs compare as numbers, case ignored)."""
    try:
        out: list[Any] = []
        for key in parse_order(text):
            col = expression(cls, key.field)
            if key.field.scope == "attributes" and key.field.path[0] == "name":
                col = col.collate(NATURAL)  # "run 9" before "run 10" (app.db.engine.natural_compare)
            _check_known(session, cls, key.field, "order_by")
            out += [col.is_(None), col.desc() if key.descending else col.asc()]
        return out
    except SearchError as exc:
        raise _problem("order_by", exc) from None


__all__ = ["FILTER_HELP", "ORDER_HELP", "SearchError", "order", "parse_filter", "parse_order", "where"]
