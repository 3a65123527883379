"""``import bayesbrt``: the distribution's name for :mod:`bayesbrt_cli`'s Python API
(docs/api.md). A thin re-export: every name is read from ``bayesbrt_cli`` on first use,
so this import loads no more than ``import bayesbrt_cli`` does."""

import bayesbrt_cli as _api

__version__ = _api.__version__
__all__ = list(_api.__all__)


def __getattr__(name: str):
    if name not in __all__:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(_api, name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
