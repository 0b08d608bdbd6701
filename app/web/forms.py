"""Form fields from the API's request schemas: one typed definition serves the CLI, the API and the dashboard.

The dashboard's "new ..." forms are generated from the OpenAPI schema of the matching ``POST /api/v1/...`` route
(itself generated from the pydantic configs in core), so defaults and bounds are never restated here. Each
:class:`Field` carries the HTML constraints the browser checks (``min``/``max``/``step``/``required``); exclusive
bounds, which HTML cannot express, travel as ``xmin``/``xmax`` and are checked by ``web/static/js/form.js``. The
server validates again and its problem+json field errors are shown next to the field named by their ``loc``.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from typing import Any, Literal

Kind = Literal[
    "integer", "number", "text", "textarea", "list", "select", "checkbox", "json", "group", "variant"
]

#: Forms the dashboard offers: name → (API path of the POST, page title, page of the created record).
FORMS: dict[str, tuple[str, str, str]] = {
    "dataset": ("/api/v1/datasets", "New dataset", "/datasets/{id}"),
    "model": ("/api/v1/models", "Train a model", "/models/{id}"),
    "experiment": ("/api/v1/experiments", "New experiment", "/experiments/{id}"),
    "reproduce": ("/api/v1/pipelines", "Reproduce the paper", "/pipelines/{id}"),
    "sweep": ("/api/v1/sweeps", "New sweep", "/sweeps/{id}"),
    "batch": ("/api/v1/experiment-batches", "New experiment batch", "/batches/{id}"),
}
#: The request model of each form in ``app.api.schemas``: only used for defaults made by a ``default_factory``,
#: which a JSON schema cannot carry (e.g. an experiment's ``nempc`` and ``reference``).
BODY_MODELS = {
    "dataset": "DatasetCreate",
    "model": "ModelCreate",
    "experiment": "ExperimentCreate",
    "reproduce": "PipelineCreate",
    "sweep": "SweepCreate",
    "batch": "BatchCreate",
}
#: Labels every record has; shown last, after the parameters of the work itself.
LABEL_FIELDS = ("name", "tags", "notes")
#: Names whose label is not their capitalised words.
ACRONYMS = {"nempc": "NEMPC controller", "dt": "Model step dt (s)", "control_dt": "Control period (s)"}
#: Unit suffixes of field names → the unit shown in the label.
UNITS = {"s": "s", "ms": "ms", "kpa": "kPa", "hz": "Hz", "rad": "rad"}

_MAX_DEPTH = 4

#: Defaults a form gives where the schema has none (a required field): the dataset form starts on the rig.
FORM_DEFAULTS: dict[str, dict[str, Any]] = {"dataset": {"plant": {"plant": "rig"}}}

#: Class and module names in the schemas' descriptions (written for the API docs) → the operator's words
#: (docs/glossary.md). Longer phrases first.
OPERATOR_WORDS: dict[str, str] = {
    "RigConfig overrides": "rig settings to change",
    "TrainConfig fields to override": "training settings to change",
    "RigConfig's fields": "the rig's settings",
    "RigConfig": "the rig's settings",
    "TrainConfig": "the training settings",
    "NEMPCConfig": "NEMPC settings",
    "SamplingConfig": "sampling planner settings",
    "ExperimentSpec": "experiment spec",
    "JointParams": "joint parameters",
    "DEFAULTS entry": "rig parameter",
    "OVERRIDE_BOUNDS": "the rig's parameter bounds",
    "(kind = error)": "(kind = combined)",
}
_ROLE = re.compile(r":(?:class|func|meth|mod|data|attr|obj):`~?([\w.]+)`")
_MODULE = re.compile(r"\s*\((?:see )?core(?:\.\w+)+\)|\bcore(?:\.\w+)+\.?")


def operator_text(text: str) -> str:
    """``text`` (a schema description or title) in an operator's words: no Sphinx roles, no module paths, no
    class names (:data:`OPERATOR_WORDS`), no reST literals' backquotes."""
    if not text:
        return text
    text = _ROLE.sub(lambda m: m.group(1).rsplit(".", 1)[-1], text)
    text = _MODULE.sub("", text)
    for name, words in OPERATOR_WORDS.items():
        text = text.replace(name, words)
    text = text.replace("``", "")
    return " ".join(text.split())


@dataclass
class Field:
    """One input (or a group of them) of a generated form. ``name`` is the dotted path of the body's field."""

    name: str
    label: str
    kind: Kind
    help: str = ""
    required: bool = False
    nullable: bool = False
    default: Any = None
    min: float | None = None
    max: float | None = None
    xmin: float | None = None
    xmax: float | None = None
    step: str | None = None
    options: list[Any] = field(default_factory=list)
    children: list[Field] = field(default_factory=list)
    max_length: int | None = None
    item_type: str = "string"
    #: kind "variant": the discriminator's name; ``children`` holds one group per option (same order).
    discriminator: str = ""
    #: Distinguishes the DOM ids of same-named fields in different variants of a union.
    dom_key: str = ""

    @property
    def dom_id(self) -> str:
        return "f-" + (self.dom_key or self.name).replace(".", "-").replace("#", "--")

    @property
    def default_text(self) -> str:
        """The default as the input's initial value ("" when there is none)."""
        if self.default is None:
            return ""
        if self.kind == "json":
            return json.dumps(self.default, indent=1)
        if self.kind == "list" and isinstance(self.default, list):
            return ", ".join(str(v) for v in self.default)
        if isinstance(self.default, bool):
            return "true" if self.default else "false"
        return str(self.default)

    @property
    def constraint_text(self) -> str:
        """Bounds in words, for the hint under the input (e.g. "1 – 1000")."""
        parts: list[str] = []
        lo = self.min if self.min is not None else self.xmin
        hi = self.max if self.max is not None else self.xmax
        if hi is not None and abs(hi) >= 1e12:  # an id's or a seed's technical limit says nothing to a person
            hi = None
        if lo is not None and hi is not None:
            parts.append(
                f"{_num(lo)}{'' if self.xmin is None else ' (excl.)'} – {_num(hi)}"
                f"{'' if self.xmax is None else ' (excl.)'}"
            )
        elif lo is not None:
            parts.append(f"{'>' if self.xmin is not None else '≥'} {_num(lo)}")
        elif hi is not None:
            parts.append(f"{'<' if self.xmax is not None else '≤'} {_num(hi)}")
        return ", ".join(parts)


def _num(v: float) -> str:
    return str(int(v)) if float(v).is_integer() and abs(v) < 1e15 else f"{v:g}"


def request_schema(openapi: dict[str, Any], path: str, method: str = "post") -> dict[str, Any] | None:
    """The JSON schema of the JSON body of ``method path`` in ``openapi``, or None when the route is absent."""
    op = openapi.get("paths", {}).get(path, {}).get(method)
    if not op:
        return None
    content = op.get("requestBody", {}).get("content", {})
    schema = (content.get("application/json") or {}).get("schema")
    if schema is None:
        return None
    return _resolve(openapi, schema)


def _resolve(openapi: dict[str, Any], schema: dict[str, Any]) -> dict[str, Any]:
    seen = 0
    while "$ref" in schema and seen < 20:
        ref = schema["$ref"]
        if not ref.startswith("#/"):
            break
        node: Any = openapi
        for part in ref[2:].split("/"):
            node = node.get(part, {})
        schema = {**node, **{k: v for k, v in schema.items() if k != "$ref"}}
        seen += 1
    return schema


def fields_from_schema(
    openapi: dict[str, Any], schema: dict[str, Any], prefix: str = "", defaults: dict[str, Any] | None = None
) -> list[Field]:
    """The form's fields for an object ``schema``: its own fields in schema order, then the record's labels.

    ``defaults``: values for fields whose default the schema cannot carry (made by a ``default_factory``).
    """
    schema = _resolve(openapi, schema)
    required = set(schema.get("required", []))
    defaults = defaults or {}
    props = schema.get("properties", {})
    order = [n for n in props if n not in LABEL_FIELDS] + [n for n in props if n in LABEL_FIELDS]
    out: list[Field] = []
    for name in order:
        prop = props[name]
        if "default" not in prop and name in defaults:
            prop = {**prop, "default": defaults[name]}
        out.append(_field(openapi, f"{prefix}{name}", name, prop, name in required, 0))
    return out


def factory_defaults(form: str) -> dict[str, Any]:
    """JSON values of the ``default_factory`` defaults of ``form``'s request model (empty if unavailable)."""
    try:
        from pydantic import BaseModel, TypeAdapter

        import app.api.schemas as schemas

        model = getattr(schemas, BODY_MODELS[form])
    except (ImportError, AttributeError, KeyError):
        return {}
    out: dict[str, Any] = {}
    for name, info in model.model_fields.items():
        if info.default_factory is None:
            continue
        try:
            value = info.default_factory()  # type: ignore[call-arg]
            if isinstance(value, BaseModel):
                out[name] = value.model_dump(mode="json")
            else:
                out[name] = TypeAdapter(Any).dump_python(value, mode="json")
        except Exception:  # a factory that needs context: leave the server's default to the server
            continue
    return out


def label_for(name: str, title: str | None) -> str:
    """A person's label: the schema's title unless it is pydantic's automatic one, else from the name."""
    auto = name.replace("_", " ").title()
    if title and title != auto:
        return title
    if name in ACRONYMS:
        return ACRONYMS[name]
    words = name.split("_")
    unit = ""
    if len(words) > 1 and words[-1].lower() in UNITS:
        unit = f" ({UNITS[words.pop().lower()]})"
    if len(words) > 1 and words[-1] == "id":
        words[-1] = "ID"
    text = " ".join(words)
    return text[:1].upper() + text[1:] + unit


def _field(
    openapi: dict[str, Any], path: str, name: str, prop: dict[str, Any], required: bool, depth: int
) -> Field:
    via_ref = "$ref" in prop
    prop = _resolve(openapi, prop)
    # A referenced model's title is its class name (e.g. "NEMPCConfig"): label the field by its own name.
    label = operator_text(label_for(name, None if via_ref else prop.get("title")))
    help_text = _first_sentence(prop.get("description", ""))
    default = prop.get("default")
    nullable = False
    variants = prop.get("anyOf") or prop.get("oneOf")
    core = prop
    if variants:
        resolved = [_resolve(openapi, v) for v in variants]
        non_null = [v for v in resolved if v.get("type") != "null"]
        nullable = len(non_null) < len(resolved)
        disc = (prop.get("discriminator") or {}).get("propertyName") or _const_key(openapi, non_null)
        if len(non_null) == 1:
            core = {**non_null[0], **{k: v for k, v in prop.items() if k not in ("anyOf", "oneOf")}}
        elif all("const" in v or "enum" in v for v in non_null):
            options = [o for v in non_null for o in ([v["const"]] if "const" in v else v["enum"])]
            core = {"enum": options}
        elif disc and depth < _MAX_DEPTH and all(v.get("properties", {}).get(disc) for v in non_null):
            return _variant(
                openapi, path, label, help_text, default, disc, non_null, required, nullable, depth
            )
        else:
            core = {"type": "union"}
    base = Field(
        name=path,
        label=label,
        kind="json",
        help=help_text,
        required=required,
        nullable=nullable,
        default=default,
    )
    enum = core.get("enum") if "enum" in core else ([core["const"]] if "const" in core else None)
    typ = core.get("type")
    items = _resolve(openapi, core.get("items") or {})
    if enum is not None:
        base.kind = "select"
        base.options = list(enum)
    elif typ == "boolean":
        base.kind = "checkbox"
    elif typ in ("integer", "number"):
        base.kind = typ
        base.step = "1" if typ == "integer" else "any"
        base.min = _finite(core.get("minimum"))
        base.max = _finite(core.get("maximum"))
        xmin, xmax = _finite(core.get("exclusiveMinimum")), _finite(core.get("exclusiveMaximum"))
        if typ == "integer":
            # An exclusive integer bound is an inclusive one a step further in.
            if xmin is not None:
                base.min = math.floor(xmin) + 1 if base.min is None else max(base.min, math.floor(xmin) + 1)
            if xmax is not None:
                base.max = math.ceil(xmax) - 1 if base.max is None else min(base.max, math.ceil(xmax) - 1)
            base.min = None if base.min is None else math.ceil(base.min)
            base.max = None if base.max is None else math.floor(base.max)
        else:
            base.xmin, base.xmax = xmin, xmax
    elif typ == "string":
        base.max_length = core.get("maxLength")
        base.kind = "textarea" if (base.max_length or 0) > 1000 else "text"
    elif typ == "array" and items.get("type") in ("string", "number", "integer") and "enum" not in items:
        base.kind = "list"
        base.item_type = str(items["type"])
        base.help = (base.help + " " if base.help else "") + "Comma-separated."
    elif typ == "object" and core.get("properties") and depth < _MAX_DEPTH:
        base.kind = "group"
        req = set(core.get("required", []))
        base.children = [
            _field(openapi, f"{path}.{k}", k, v, k in req, depth + 1) for k, v in core["properties"].items()
        ]
        if not help_text:
            base.help = _first_sentence(core.get("description", ""))
    return base


def _const_key(openapi: dict[str, Any], variants: list[dict[str, Any]]) -> str | None:
    """A union without a declared discriminator whose variants each fix one property to a distinct constant
    (e.g. ``planner: "nempc" | "mppi"``): that property's name, else None."""
    if len(variants) < 2:
        return None
    first = variants[0].get("properties", {})
    for name in first:
        values = []
        for v in variants:
            p = _resolve(openapi, v.get("properties", {}).get(name) or {})
            c = p.get("const", (p.get("enum") or [None])[0] if len(p.get("enum") or []) == 1 else None)
            if c is None:
                break
            values.append(c)
        else:
            if len(set(map(str, values))) == len(values):
                return str(name)
    return None


def _first_sentence(text: str) -> str:
    """The first sentence of a docstring-like description (the rest is for the API docs), in an operator's
    words (:func:`operator_text`)."""
    text = operator_text(" ".join(text.split()))
    for stop in (". ", ".\n"):
        if stop in text:
            return text[: text.index(stop) + 1]
    return text


def _variant(
    openapi: dict[str, Any],
    path: str,
    label: str,
    help_text: str,
    default: Any,
    disc: str,
    variants: list[dict[str, Any]],
    required: bool,
    nullable: bool,
    depth: int,
) -> Field:
    """A discriminated union: a select of the discriminator's values and one group of fields per value."""
    options: list[Any] = []
    groups: list[Field] = []
    for v in variants:
        dprop = v["properties"][disc]
        value = dprop.get("const", (dprop.get("enum") or [dprop.get("default")])[0])
        options.append(value)
        req = set(v.get("required", []))
        children = []
        for k, p in v.get("properties", {}).items():
            if k == disc:
                continue
            if isinstance(default, dict) and default.get(disc) == value and k in default:
                p = {**_resolve(openapi, p), "default": default[k]}
            child = _field(openapi, f"{path}.{k}", k, p, k in req, depth + 1)
            _rekey(child, f"{path}#{value}.{k}")
            children.append(child)
        groups.append(
            Field(
                name=f"{path}#{value}",
                label=str(value).replace("_", " "),
                kind="group",
                help=_first_sentence(v.get("description", "")),
                children=children,
            )
        )
    chosen = default.get(disc) if isinstance(default, dict) else None
    return Field(
        name=path,
        label=label,
        kind="variant",
        help=help_text,
        required=required,
        nullable=nullable,
        default=chosen if chosen in options else options[0],
        options=options,
        children=groups,
        discriminator=disc,
    )


def _rekey(f: Field, key: str) -> None:
    f.dom_key = key
    for c in f.children:
        _rekey(c, key + c.name[len(f.name) :])


def _finite(v: Any) -> float | None:
    if isinstance(v, int | float) and math.isfinite(v):
        return v
    return None
