"""Linear analysis of the joint and its controllers: models, identification, stability, tuning.

Everything takes a `drivers.params.JointParams` and returns frozen pydantic models that
serialise to plain JSON (complex numbers as [re, im] pairs). The torque loop alone is
app.analysis.torque, the whole verdict and the one way to run it app.analysis.summary (both
imported by name: they use app.experiments and app.control, which use this package). Each name
loads its module on first use: a run's metrics take the inflection tangent without scipy (0.3 s).
"""

import lazy_loader

# The names and where they come from are the stub's (__init__.pyi, which type checkers read).
__getattr__, __dir__, __all__ = lazy_loader.attach_stub(__name__, __file__)
