"""Which math setting changes which bytes on this machine: a fingerprint (SHA-256 prefix) of each library's
results, computed in a fresh process per setting, native kernels first, then one setting at a time, then the
portable set. A setting that leaves a fingerprint as it is changes nothing on this CPU (it may on another).

    python benchmarks/kernel_fingerprints.py            # a markdown table on stdout
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

PROBE = r"""
import hashlib, json, numpy as np, torch
from pilotcore.aircraft.params import AircraftParams
from pilotcore.aircraft.source import SourceAircraft
torch.set_num_threads(1)
def digest(*arrays):
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a.detach().numpy() if hasattr(a, "detach") else a).tobytes())
    return h.hexdigest()[:8]
g = torch.Generator().manual_seed(0)
a, b = torch.randn(257, 129, generator=g), torch.randn(129, 65, generator=g)
torch.manual_seed(0)
lstm, head = torch.nn.LSTM(18, 64, batch_first=True), torch.nn.Linear(64, 4)
x = torch.randn(32, 50, 18, generator=g)
y, _ = lstm(x)
out = {"torch capability": torch.backends.cpu.get_cpu_capability(), "matmul (MKL)": digest(a @ b),
       "LSTM forward (oneDNN)": digest(y)}
head(y).tanh().pow(2).mean().backward()
torch.optim.Adam([*lstm.parameters(), *head.parameters()], lr=1e-3).step()
out["LSTM+Linear backward, Adam"] = digest(*lstm.parameters(), *head.parameters())
z = np.random.default_rng(0).standard_normal(10001)
out["numpy exp, log1p, arctan"] = digest(np.exp(z), np.log1p(np.abs(z)), np.arctan(z))
out["numpy matmul (OpenBLAS)"] = digest(np.outer(z[:300], z[:300]) @ z[:300])
plane = SourceAircraft(AircraftParams())
plane.reset_to(np.linspace(600, 900, 8), np.linspace(10000, 20000, 8))
for k in range(200):
    plane.step(np.clip(plane.trim_commands + 0.02 * np.sin(0.05 * k), -1, 1))
out["source F-16 (numba)"] = digest(plane.observation())
print(json.dumps(out))
"""

SETTINGS: list[tuple[str, dict[str, str]]] = [
    ("native", {"PILOT_KERNELS": "native"}),
    ("native + MKL_CBWR=AVX2", {"PILOT_KERNELS": "native", "MKL_CBWR": "AVX2"}),
    ("native + MKL_CBWR=COMPATIBLE", {"PILOT_KERNELS": "native", "MKL_CBWR": "COMPATIBLE"}),
    ("native + ATEN_CPU_CAPABILITY=avx2", {"PILOT_KERNELS": "native", "ATEN_CPU_CAPABILITY": "avx2"}),
    ("native + ONEDNN_MAX_CPU_ISA=AVX2", {"PILOT_KERNELS": "native", "ONEDNN_MAX_CPU_ISA": "AVX2"}),
    ("native + NPY_DISABLE_CPU_FEATURES", {"PILOT_KERNELS": "native",
                                           "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR"}),
    ("native + OPENBLAS_CORETYPE=Haswell", {"PILOT_KERNELS": "native", "OPENBLAS_CORETYPE": "Haswell"}),
    ("native + NUMBA_CPU_NAME=haswell", {"PILOT_KERNELS": "native", "NUMBA_CPU_NAME": "haswell"}),
    ("portable", {}),
    ("portable + NUMBA_CPU_NAME=haswell, MKL_ENABLE_INSTRUCTIONS=AVX2",
     {"NUMBA_CPU_NAME": "haswell", "MKL_ENABLE_INSTRUCTIONS": "AVX2"}),
]


def fingerprint(env: dict[str, str]) -> dict[str, str]:
    # Only PILOT_KERNELS and the named settings: the portable ones are unset first, so "native" is native.
    base = {k: v for k, v in os.environ.items() if k not in ("MKL_CBWR", "MKL_DYNAMIC", "ATEN_CPU_CAPABILITY",
                                                             "ONEDNN_MAX_CPU_ISA", "NPY_DISABLE_CPU_FEATURES",
                                                             "OPENBLAS_CORETYPE", "PILOT_KERNELS")}
    code = "import pilotcore\n" + PROBE
    done = subprocess.run([sys.executable, "-c", code], env={**base, **env}, capture_output=True, text=True,
                          check=True)
    return dict(json.loads(done.stdout.strip().splitlines()[-1]))


def main() -> None:
    rows = [(name, fingerprint(env)) for name, env in SETTINGS]
    columns = list(rows[0][1])
    print("| setting | " + " | ".join(columns) + " |")
    print("|---" * (len(columns) + 1) + "|")
    native = rows[0][1]
    for name, values in rows:
        cells = [values[c] if c == "torch capability" or values[c] == native[c] or name == "native"
                 else f"**{values[c]}**" for c in columns]
        print(f"| {name} | " + " | ".join(cells) + " |")
    print("\nBold: differs from the native kernels of this CPU.")


if __name__ == "__main__":
    main()
