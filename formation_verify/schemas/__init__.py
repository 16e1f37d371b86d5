"""JSON Schemas shipped with the package: the config file and the certificate file.

- ``config.schema.json``: a set-up file (TOML, as parsed) that every command reads;
- ``certificate.schema.json``: the file of ``formation-verify certify --json``.

They describe structure for editors and other tools; the loaders
(:func:`formation_verify.spec.load_spec`, ``formation-verify check``) stay the judges of
what a file means. :func:`validate` needs the optional ``jsonschema`` package.
"""
from __future__ import annotations

import json
from importlib import resources
from typing import Any

__all__ = ["SCHEMAS", "schema", "validate"]

#: Schema name -> file in this folder.
SCHEMAS = {"config": "config.schema.json", "certificate": "certificate.schema.json"}


def schema(name: str) -> dict[str, Any]:
    """The JSON Schema ``name`` ("config" or "certificate") as a dict."""
    if name not in SCHEMAS:
        raise ValueError(f"schema: expected one of {', '.join(SCHEMAS)}, got {name!r}")
    return json.loads(resources.files(__name__).joinpath(SCHEMAS[name]).read_text(encoding="utf-8"))


def validate(instance: Any, name: str) -> None:
    """Validate ``instance`` (parsed TOML or JSON) against schema ``name``.

    Raises
    ------
    jsonschema.ValidationError
        The first violation (its ``json_path`` names the key).
    ImportError
        jsonschema is not installed (``pip install jsonschema``).
    """
    try:
        import jsonschema
    except ImportError:
        raise ImportError("validating against a schema needs jsonschema: pip install jsonschema") from None
    jsonschema.Draft202012Validator.check_schema(schema(name))
    jsonschema.validate(instance, schema(name), cls=jsonschema.Draft202012Validator)
