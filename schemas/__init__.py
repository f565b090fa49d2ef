"""Declarative definitions: the codeless USD schema plugin and the JSON Schemas.

Nothing here is code; this module only tells others where the files are.
"""
from pathlib import Path

SCHEMAS_DIR = Path(__file__).resolve().parent
