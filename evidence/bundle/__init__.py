"""Evidence bundles: items, manifest, validation, verify, trust, pack."""

from .items import build_item, figure_entry, load_schema, validate_item
from .manifest import add_to_manifest, verify_bundle
from .store import Bundle, read_bundle, write_bundle

__all__ = ["Bundle", "add_to_manifest", "build_item", "figure_entry", "load_schema",
           "read_bundle", "validate_item", "verify_bundle", "write_bundle"]
