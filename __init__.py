"""hydrotwin: a digital twin of an open-circuit hydraulic actuator.

``hydrotwin.twin`` is the pure core (parameters, physics, estimator, envelope, verdicts; the
virtual plant in ``hydrotwin.twin.plant``); ``hydrotwin.adapters`` holds everything that touches
the outside (CAN, Zenoh, recordings, Rerun, the virtual rig's runner, the CLI).
"""


def __getattr__(name: str):
    if name == "__version__":  # looked up only when asked: the CLI's start-up stays lean
        from importlib.metadata import PackageNotFoundError, version

        try:
            return version("hydrotwin")
        except PackageNotFoundError:  # a source tree that is not installed
            return "0+unknown"
    raise AttributeError(name)
