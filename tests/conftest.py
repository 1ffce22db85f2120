import os
from pathlib import Path

import jax

# Two host devices so that sharding is exercised on any CI machine (set before any
# backend is initialised; the product itself uses one device per core).
jax.config.update("jax_num_cpu_devices", 2)

# One persistent compile cache for the whole session, shared with every subprocess the
# tests start (run_sweep.py reads JAXIK_CACHE). Most of the suite's time is compiling:
# a fresh ``jax.jit`` closure, a second module and each CLI subprocess would otherwise
# compile the same kernels again; the cache is keyed by the program, so identical
# programs hit it whoever compiles them. JAXIK_TEST_CACHE picks the folder ("off": none;
# default: the product's own cache folder, so a second run starts warm).
_cache = os.environ.get("JAXIK_TEST_CACHE", str(Path.home() / ".cache" / "jaxik" / "xla"))
if _cache != "off":
    os.environ["JAXIK_CACHE"] = _cache
    jax.config.update("jax_compilation_cache_dir", _cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.3)
else:
    os.environ["JAXIK_CACHE"] = "off"
