"""SciPy's sampler of the Kolmogorov distribution, for comparison with the Rust bench.

`scipy.stats.kstwobign.rvs` samples by numerical inversion of the cdf (the generic
inverse-transform default). Prints draws per second (median of five runs) and a sanity check of
the sample. Exits 0 with a note when SciPy is not installed.

Run: python3 monte_carlo/benches/scipy_kstwobign.py
"""
import statistics
import sys
import time

try:
    import numpy as np
    from scipy.stats import kstwobign
except ImportError:
    print("SciPy is not installed; skipping the kstwobign comparison (pip install scipy)")
    sys.exit(0)

N = 1_000_000
rng = np.random.default_rng(20240601)
wall, cpu = [], []
for _ in range(5):
    t, c = time.perf_counter(), time.process_time()
    x = kstwobign.rvs(size=N, random_state=rng)
    wall.append(time.perf_counter() - t)
    cpu.append(time.process_time() - c)
rate = N / statistics.median(wall) / 1e6
cpu_rate = N / statistics.median(cpu) / 1e6
print(
    f"scipy.stats.kstwobign.rvs: {rate:.2f} M samples/s wall, {cpu_rate:.2f} M per CPU-second"
    f" (single thread, N = {N})"
)
print(f"  sample check: P(K > 1) = {np.mean(x > 1.0):.4f} (exact 0.2700)")
