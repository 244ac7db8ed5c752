"""Memory guard of the exact GP: estimate the n x n matrices before allocating any of them.

An exact GP on n points needs several dense n x n float64 matrices at once. Fitting (GPyTorch's
kernel with autograd, our closed-form MLL gradient) holds the distance/kernel intermediates,
the Cholesky factor of K + jitter I, K^-1 and the gradient; conditioning holds K then L. The
copy counts below were measured on this machine (peak RSS growth / (8 n^2): 6.3 while fitting at
n = 3000, 4.1 while conditioning two outputs at n = 5000) and rounded up. For the seed's 50k
case one float64 matrix alone is 18.6 GiB.
"""

from __future__ import annotations

from pathlib import Path

__all__ = [
    "InsufficientMemoryError",
    "FIT_MATRIX_COPIES",
    "CONDITION_MATRIX_COPIES",
    "gp_memory_bytes",
    "available_memory_bytes",
    "check_gp_memory",
]

FIT_MATRIX_COPIES = 7  # simultaneous n_fit x n_fit matrices while fitting one output (forward + backward)
CONDITION_MATRIX_COPIES = 3  # n x n temporaries while conditioning one output (d2, K, L), plus one L kept per output
GIB = 2.0**30


class InsufficientMemoryError(MemoryError):
    """The exact GP would need more memory than the machine has; raised before allocating."""


def gp_memory_bytes(n_fit: int, n_condition: int, itemsize: int = 8, n_outputs: int = 2) -> int:
    """Peak bytes of the n x n matrices: max(fitting on n_fit, conditioning n_outputs GPs on n_condition)."""
    cond = (CONDITION_MATRIX_COPIES + n_outputs) * n_condition**2
    return int(itemsize * max(FIT_MATRIX_COPIES * n_fit**2, cond))


def available_memory_bytes(meminfo: str | Path = "/proc/meminfo") -> int:
    """MemAvailable from /proc/meminfo, bytes (what can be allocated without swapping)."""
    for line in Path(meminfo).read_text().splitlines():
        if line.startswith("MemAvailable:"):
            return int(line.split()[1]) * 1024
    raise OSError(f"no MemAvailable line in {meminfo}")


def check_gp_memory(
    n_fit: int, n_condition: int, itemsize: int = 8, limit_bytes: int | None = None, n_outputs: int = 2
) -> dict:
    """Raise InsufficientMemoryError if the estimate exceeds `limit_bytes` (default: MemAvailable).

    Returns the estimate record {needed_gib, available_gib, n_fit, n_condition} when it fits.
    """
    need = gp_memory_bytes(n_fit, n_condition, itemsize, n_outputs)
    have = available_memory_bytes() if limit_bytes is None else int(limit_bytes)
    record = {
        "n_fit": int(n_fit),
        "n_condition": int(n_condition),
        "needed_gib": need / GIB,
        "available_gib": have / GIB,
        "limit_source": "MemAvailable (/proc/meminfo)" if limit_bytes is None else "override",
    }
    if need > have:
        raise InsufficientMemoryError(
            f"exact GP on {n_condition} points (hyperparameters fitted on {n_fit}) needs about "
            f"{need / GIB:.1f} GiB for its {itemsize * 8}-bit n x n kernel matrices "
            f"({FIT_MATRIX_COPIES} x {n_fit}^2 fitting, {CONDITION_MATRIX_COPIES + n_outputs} x {n_condition}^2 "
            "conditioning) "
            f"but only {have / GIB:.1f} GiB is available ({record['limit_source']}); "
            "use fewer training points (--gp-fit-points shrinks only the fitting part) or a machine with more memory"
        )
    return record
