"""Compiled queries, cached on disk: a skill's query compiled by AOTInductor once per skill,
machine and torch (``query.compile_query``), kept in ``cache.cache_folder()`` and checked
against the eager float64 query every time it is loaded."""

from ncds_drake.compiled.cache import ENV, Cache, CacheWarning, cache_folder
from ncds_drake.compiled.query import CompiledQuery, compile_query, is_cached

__all__ = ["ENV", "Cache", "CacheWarning", "CompiledQuery", "cache_folder", "compile_query", "is_cached"]
