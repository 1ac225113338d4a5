"""Demonstrations, their readers, cache and data module (``vaedmp.data``)."""
