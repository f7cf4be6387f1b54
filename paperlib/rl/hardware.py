"""What this machine computes fast: a GPU, or bf16 natively on the CPU; a run whose precision it would only emulate is refused."""

from __future__ import annotations

from pathlib import Path

# CPU flags of native bf16 arithmetic (AVX512-BF16, AMX): without them torch emulates bf16, about 100x slower
# than fp32 (1 GFLOP/s against 90 on one AVX2 core at n = 256)
BF16_FLAGS = frozenset({"avx512_bf16", "amx_bf16"})


def cpu_flags(cpuinfo: Path = Path("/proc/cpuinfo")) -> set[str]:
    """The CPU's feature flags (Linux); empty where they cannot be read."""
    try:
        line = next(x for x in cpuinfo.read_text().splitlines() if x.startswith("flags"))
    except (OSError, StopIteration):
        return set()
    return set(line.split(":", 1)[1].split())


def gpu_available() -> bool:
    import torch

    return torch.cuda.is_available()


def check_precision(profile, gpu: bool | None = None, flags: set[str] | None = None) -> None:
    """Refuse, before any work, a profile whose agent computes in bf16 on a CPU that only emulates it."""
    if profile.agent.precision != "bf16":
        return
    gpu = gpu_available() if gpu is None else gpu
    flags = cpu_flags() if flags is None else flags
    if not gpu and not flags & BF16_FLAGS:
        raise RuntimeError(
            f"profile {profile.name!r} computes in bf16, which this CPU only emulates (none of its flags is "
            f"{' or '.join(sorted(BF16_FLAGS))}): about 100x slower than fp32. Run it on a GPU (LAUNCH=slurm), "
            f"or on a CPU with native bf16; or use a profile in fp32 (tiny, small, medium)"
        )
