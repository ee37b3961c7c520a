"""Regenerates kolmogorov_mpmath_grid.csv: Q, F and the density of the Kolmogorov distribution
at 40 significant digits with mpmath, on 240 points of [0.05, 6].

Each value is taken from the series that converges fast at that point, evaluated with 60-digit
working precision, and the complement is formed in the same precision, so every column is
exact to far beyond double precision. Run: python3 make_mpmath_grid.py > kolmogorov_mpmath_grid.csv
"""
import mpmath as mp

mp.mp.dps = 60


def values(b):
    b = mp.mpf(b)
    if b < 1:
        s = mp.nsum(lambda k: mp.e ** (-((2 * k - 1) ** 2) * mp.pi ** 2 / (8 * b * b)), [1, mp.inf])
        cdf = mp.sqrt(2 * mp.pi) / b * s
        t = mp.nsum(
            lambda k: ((2 * k - 1) ** 2 * mp.pi ** 2 / (4 * b * b) - 1)
            * mp.e ** (-((2 * k - 1) ** 2) * mp.pi ** 2 / (8 * b * b)),
            [1, mp.inf],
        )
        pdf = mp.sqrt(2 * mp.pi) / b ** 2 * t
        sf = 1 - cdf
    else:
        sf = 2 * mp.nsum(lambda k: (-1) ** (k - 1) * mp.e ** (-2 * k * k * b * b), [1, mp.inf])
        pdf = 8 * b * mp.nsum(lambda k: (-1) ** (k - 1) * k * k * mp.e ** (-2 * k * k * b * b), [1, mp.inf])
        cdf = 1 - sf
    return sf, cdf, pdf


print("b,sf,cdf,pdf")
for i in range(240):
    b = 0.05 + (6 - 0.05) * i / 239
    b = float(b)
    sf, cdf, pdf = values(mp.mpf(repr(b)))
    print(f"{b!r},{mp.nstr(sf, 40)},{mp.nstr(cdf, 40)},{mp.nstr(pdf, 40)}")
