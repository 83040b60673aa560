"""Settings shared by the test modules."""

from hypothesis import settings

# The core's array functions run kernels that numba compiles (or loads from its cache) on their first call, which
# can take a second inside whichever example comes first: no per-example deadline, the examples themselves are
# what the property tests check.
settings.register_profile("swarm", deadline=None)
settings.load_profile("swarm")
