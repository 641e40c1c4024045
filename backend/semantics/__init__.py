"""Semantics: captions, re-shots, uncertainty, object-level RAG (paper section 3.2)."""
