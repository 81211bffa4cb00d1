"""emse3: robust stereo visual odometry with EM-SE(3) (Dubbelman, van der Mark, Groen, IROS 2008).

The Python API (:mod:`emse3_cli.api`), loaded on first use so that ``emse3 --help`` stays light::

    import emse3_cli as emse3
    seq = emse3.open_sequence("path/to/sequence_or.bag")
    result = emse3.run(seq)
    result.poses, result.motion_covariances        # (N, 4, 4), (N-1, 6, 6)
"""
__version__ = "0.1.0"

#: the API's names (emse3_cli.api)
_API = ("open_sequence", "run", "run_folder", "Result", "evaluate", "plot", "render_loop",
        "load_config")

__all__ = ["__version__", *_API]


def __getattr__(name: str):
    if name in _API:
        from . import api
        return getattr(api, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
