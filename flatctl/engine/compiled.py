"""CasADi Functions compiled once to a shared library, cached on disk under a hash of the source.

The closed loop's vector field, its Jacobian and the signal functions a run assembles its result
from are generated as C by CasADi, compiled with the system's C compiler (:data:`FLAGS`) and
loaded with :func:`casadi.external`. The library is stored in a cache folder under the SHA-256 of
the generated source, the compiler and its flags: a rerun in a new process compiles nothing, and a
changed problem (another constraint, another gain) generates another source, hence another
library. The library is compiled to a temporary name in the cache folder and renamed into place
(atomic on one file system), so processes sharing the cache never load a half-written file.

Where no C compiler is found, callers fall back to CasADi's virtual machine and
:class:`CompilerMissingWarning` says so.

Environment
-----------
``FLATCTL_CACHE_DIR``
    The cache folder (default ``$XDG_CACHE_HOME/flatctl``, else ``~/.cache/flatctl``).
``FLATCTL_CC``
    The C compiler (default: ``cc``, ``gcc`` or ``clang`` on the ``PATH``); empty or ``none``:
    no compiler (the virtual machine).
``FLATCTL_COMPILE``
    ``0`` makes the default of ``simulate(..., jit=None)`` the virtual machine without a warning
    (the test suite sets it: hundreds of one-off cascades).
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

import casadi as ca

from ..errors import ConfigurationError, FlatctlWarning

__all__ = [
    "FLAGS",
    "CompilerMissingWarning",
    "Library",
    "cache_dir",
    "compile_functions",
    "find_compiler",
    "use_compiled",
    "use_compiled_for",
]

#: Compiler flags of the loop library: ``-O1`` with the inlining, interprocedural constant
#: propagation (with cloning) and loop vectorisation of ``-O2``/``-O3``. On the generated code
#: (straight-line functions, and the loops over the walls of a stacked barrier's call nodes)
#: they run as fast as ``-O3`` and compile in half the time (docs/speed.md, "The optimisation
#: level"); none of them reassociates floating-point operations, so the values are ``-O3``'s.
#: Flags a compiler does not know (clang: ``-fipa-cp``) it ignores with a warning.
FLAGS = (
    "-O1",
    "-finline-functions",
    "-finline-small-functions",
    "-fipa-cp",
    "-fipa-cp-clone",
    "-ftree-vectorize",
    "-fPIC",
    "-shared",
)


class CompilerMissingWarning(FlatctlWarning):
    """No C compiler was found: the closed loop runs on CasADi's virtual machine (slower)."""


def find_compiler() -> str | None:
    """Path of the C compiler to use, or ``None`` (see ``FLATCTL_CC``)."""
    chosen = os.environ.get("FLATCTL_CC")
    if chosen is not None:
        if chosen.strip().lower() in ("", "none"):
            return None
        return shutil.which(chosen) or (chosen if Path(chosen).is_file() else None)
    for name in ("cc", "gcc", "clang"):
        found = shutil.which(name)
        if found:
            return found
    return None


def cache_dir() -> Path:
    """The library cache folder (created on first use; see ``FLATCTL_CACHE_DIR``)."""
    explicit = os.environ.get("FLATCTL_CACHE_DIR")
    if explicit:
        return Path(explicit)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "flatctl"


def use_compiled(requested: bool | None, what: str = "the closed loop") -> bool:
    """Resolve a ``jit`` option: ``True``/``None`` compile where a compiler exists, ``False``
    never. Without a compiler, warns (:class:`CompilerMissingWarning`) unless the default was
    turned off by ``FLATCTL_COMPILE=0``."""
    if requested is False:
        return False
    if requested is None and os.environ.get("FLATCTL_COMPILE", "1").strip() == "0":
        return False
    if find_compiler() is None:
        warnings.warn(
            f"no C compiler found (set FLATCTL_CC, or install cc/gcc/clang): {what} runs on "
            "CasADi's virtual machine, several times slower",
            CompilerMissingWarning,
            stacklevel=3,
        )
        return False
    return True


class Library:
    """A compiled shared library of CasADi Functions.

    Attributes
    ----------
    path : Path
        The cached ``.so``.
    compiled : bool
        True if this call compiled it, False if it was found in the cache.
    seconds : float
        Time spent generating, hashing and (if needed) compiling (s).
    """

    def __init__(self, path: Path, names: Sequence[str], compiled: bool, seconds: float) -> None:
        self.path, self.compiled, self.seconds = path, compiled, seconds
        self.names = tuple(names)
        self._loaded: dict[str, ca.Function] = {}
        self._cdll: ctypes.CDLL | None = None

    def __getitem__(self, name: str) -> ca.Function:
        """The Function ``name`` of the library, loaded with :func:`casadi.external`."""
        if name not in self._loaded:
            self._loaded[name] = ca.external(name, str(self.path))
        return self._loaded[name]

    def symbol(self, name: str) -> ctypes._CFuncPtr:
        """The C function ``name`` of the library (e.g. a driver of ``extra_source``), through
        :mod:`ctypes`; the caller sets its ``argtypes`` and ``restype``."""
        if self._cdll is None:
            self._cdll = ctypes.CDLL(str(self.path))
        return getattr(self._cdll, name)


def use_compiled_for(method: str, jit: bool | None, owner: str, what: str) -> bool:
    """Resolve a ``jit`` option for a run of ``method``: as :func:`use_compiled`, except that
    ``"dopri5"`` (a generated C driver) needs the compiled path and raises a
    :class:`~flatctl.errors.ConfigurationError` naming ``owner`` without it (``jit=False`` or no
    compiler); ``what`` names the compiled part in the warning without a compiler."""
    if method != "dopri5":
        return use_compiled(jit, what)
    if jit is not False and use_compiled(True, f"the dopri5 {what.removeprefix('the ')}"):
        return True
    raise ConfigurationError(
        f"{owner}: method='dopri5' is a generated C driver and needs the compiled path (a C "
        "compiler and jit=None or True), got jit=False or no compiler"
    )


def compile_functions(
    functions: Sequence[ca.Function],
    name: str,
    flags: Sequence[str] = FLAGS,
    extra_source: str = "",
) -> Library:
    """Generate C for ``functions`` in one file, compile it (unless cached) and return the library.

    Parameters
    ----------
    functions : sequence of casadi.Function
        SX or MX Functions; a Function named ``jac_<f>`` next to ``f`` is its Jacobian (CasADi's
        convention: :func:`casadi.external` finds it, e.g. for CVODES).
    name : str
        Stem of the file name (a C identifier).
    flags : sequence of str
        Compiler flags (part of the hash).
    extra_source : str
        C appended to the generated source (part of the hash), which may call the generated
        functions: a driver such as :mod:`flatctl.engine.dopri5`'s, reached with
        :meth:`Library.symbol`.

    Raises
    ------
    ConfigurationError
        No compiler, or the compiler failed (its message attached).
    """
    start = time.perf_counter()
    compiler = find_compiler()
    if compiler is None:
        raise ConfigurationError("compile_functions: no C compiler found (set FLATCTL_CC)")
    gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    for f in functions:
        gen.add(f)
    source = gen.dump() + (f"\n{extra_source}" if extra_source else "")
    digest = hashlib.sha256(
        "\n".join([source, compiler, *flags, ca.__version__]).encode()
    ).hexdigest()[:24]
    folder = cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    target = folder / f"{name}_{digest}.so"
    compiled = False
    if not target.exists():
        with tempfile.TemporaryDirectory(dir=folder, prefix=".build-") as work:
            c_file = Path(work) / f"{name}.c"
            c_file.write_text(source)
            partial = Path(work) / f"{name}.so"
            done = subprocess.run(
                [compiler, *flags, str(c_file), "-o", str(partial), "-lm"],
                capture_output=True,
                text=True,
                check=False,
            )
            if done.returncode != 0:
                raise ConfigurationError(
                    f"compile_functions: {compiler} failed on {name}.c:\n{done.stderr[-2000:]}"
                )
            with contextlib.suppress(FileExistsError):
                os.replace(partial, target)  # atomic: another process may have won the race
        compiled = True
    return Library(target, [f.name() for f in functions], compiled, time.perf_counter() - start)
