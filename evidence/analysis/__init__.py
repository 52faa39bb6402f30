"""Pure numerics of the representation analyses (arrays in, arrays out; no I/O)."""
