import jax

# Two host devices so that sharding is exercised on any CI machine (set before any
# backend is initialised; the product itself uses one device per core).
jax.config.update("jax_num_cpu_devices", 2)
