"""Choosing the Dr.Jit backend: the LLVM library, the Mitsuba variant and plugin registration.

Dr.Jit 1.5's LLVM backend aborts with LLVM 14 or 15 (``Cannot select ... fminimum``); LLVM 16 or newer
works. Dr.Jit reads ``DRJIT_LIBLLVM_PATH`` when the LLVM backend first starts, so :func:`ensure_llvm`
must run before the first ``llvm_*`` variant is set.
"""
from __future__ import annotations

import glob
import os
import re

DEFAULT_VARIANT = "llvm_ad_rgb"
MIN_LLVM_MAJOR = 16

_LIB_DIRS = ("/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib64", "/usr/lib",
             "/usr/local/lib", "/opt/homebrew/opt/llvm/lib", "/usr/local/opt/llvm/lib")

FIX_HINT = ("Install LLVM 16 or newer, e.g. on Debian/Ubuntu `apt-get install libllvm19` (as root), "
            "or point DRJIT_LIBLLVM_PATH at an existing libLLVM.so of version >= 16. "
            "`bash setup.sh` does the former when it runs as root.")


class BackendError(RuntimeError):
    """The requested Dr.Jit backend cannot run on this machine."""


def _major_from_name(path: str) -> int | None:
    m = re.search(r"libLLVM[-.]?(\d+)", os.path.basename(path))
    if m:
        return int(m.group(1))
    m = re.search(r"llvm-(\d+)", path)
    return int(m.group(1)) if m else None


def find_libllvm() -> list[tuple[int, str]]:
    """All libLLVM shared libraries found in the usual places, as (major version, path), newest first."""
    found = {}
    dirs = list(_LIB_DIRS) + sorted(glob.glob("/usr/lib/llvm-*/lib"))
    for d in dirs:
        for p in glob.glob(os.path.join(d, "libLLVM*.so*")) + glob.glob(os.path.join(d, "libLLVM*.dylib")):
            major = _major_from_name(p)
            if major is not None and major not in found:
                found[major] = p
    return sorted(found.items(), reverse=True)


def ensure_llvm() -> str | None:
    """Make sure Dr.Jit will load an LLVM it can use; return the library path chosen (None: left to Dr.Jit).

    Respects a user-set ``DRJIT_LIBLLVM_PATH``. Raises :class:`BackendError` with the fix when only
    LLVM 14/15 (or none) is installed.
    """
    user = os.environ.get("DRJIT_LIBLLVM_PATH")
    if user:
        major = _major_from_name(user)
        if not os.path.exists(user):
            raise BackendError(f"DRJIT_LIBLLVM_PATH={user!r} does not exist. {FIX_HINT}")
        if major is not None and major < MIN_LLVM_MAJOR:
            raise BackendError(f"DRJIT_LIBLLVM_PATH={user!r} is LLVM {major}; Dr.Jit 1.5 needs LLVM >= "
                               f"{MIN_LLVM_MAJOR}. {FIX_HINT}")
        return user
    libs = find_libllvm()
    good = [(m, p) for m, p in libs if m >= MIN_LLVM_MAJOR]
    if good:
        os.environ["DRJIT_LIBLLVM_PATH"] = good[0][1]
        return good[0][1]
    if libs:
        vers = ", ".join(str(m) for m, _ in libs)
        raise BackendError(f"Only LLVM {vers} found; Dr.Jit 1.5's LLVM backend aborts with these "
                           f"(`LLVM ERROR: Cannot select ... fminimum`). {FIX_HINT}")
    return None  # e.g. macOS with LLVM elsewhere: let Dr.Jit search, it reports its own error


def plugin_variants() -> list[str]:
    """The variants of this Mitsuba build that volcone's plugins run on: JIT (LLVM or CUDA) RGB variants.

    The plugins are Dr.Jit symbolic loops over RGB media: the scalar variants cannot trace them and the
    mono / spectral ones carry no RGB albedo.
    """
    import mitsuba as mi

    return [v for v in mi.variants() if v.split("_")[0] in ("llvm", "cuda") and v.endswith("_rgb")]


def check_variant(variant: str | None = None) -> str:
    """The variant to use (default ``$VOLCONE_VARIANT`` or ``llvm_ad_rgb``), refused with what this machine
    can run when it is not installed, cannot run volcone's plugins, or needs a backend that is missing."""
    import drjit as dr
    import mitsuba as mi

    variant = variant or os.environ.get("VOLCONE_VARIANT") or DEFAULT_VARIANT
    ok = plugin_variants()
    runnable = [v for v in ok if not v.startswith("cuda") or dr.has_backend(dr.JitBackend.CUDA)]
    hint = f"variants this machine can run volcone with: {', '.join(runnable) or 'none'}"
    if variant not in mi.variants():
        raise BackendError(f"Mitsuba variant {variant!r} is not installed; {hint}")
    if variant not in ok:
        raise BackendError(f"variant {variant!r} cannot run volcone's plugins (they need a JIT RGB variant, "
                           f"llvm_* or cuda_* ending in _rgb); {hint}")
    if variant.startswith("cuda") and not dr.has_backend(dr.JitBackend.CUDA):
        raise BackendError(f"variant {variant!r} needs a CUDA GPU and driver, and Dr.Jit found none; {hint}")
    return variant


def set_variant(variant: str | None = None) -> str:
    """Set the Mitsuba variant (default ``$VOLCONE_VARIANT`` or ``llvm_ad_rgb``) and register volcone's plugins.

    Raises :class:`BackendError` (see :func:`check_variant`) instead of Mitsuba's ImportError / TypeError.
    """
    import mitsuba as mi

    variant = check_variant(variant)
    if variant.startswith("llvm"):
        ensure_llvm()
    if mi.variant() != variant:
        try:
            mi.set_variant(variant)
        except (ImportError, RuntimeError) as e:
            raise BackendError(f"variant {variant!r} failed to start: {str(e).strip().splitlines()[0]}") from None
    from . import register
    register()
    return variant
