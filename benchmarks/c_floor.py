"""The compiled C floor: the same trial written in C, built with the system's compiler (-O2).

:func:`build` writes ``floor.c`` into ``benchmarks/_build/`` and compiles it with ``cc -O2``;
:func:`run` writes the inputs of one run (the very arrays the fast core uses: reference, gain
tables, draws, the table of the disturbance's time term) to a binary file, runs the program
and reads back its timings and the MSE per trial (checked against the fast core by ``run.py``).
The C loop is the fast core's loop (same operations in the same order), single-threaded.
"""

from __future__ import annotations

import shutil
import struct
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np

BUILD = Path(__file__).resolve().parent / "_build"

SOURCE = r"""
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

static double cpu_now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

static int cmp(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static double *read_doubles(FILE *f, long n) {
    double *p = malloc(sizeof(double) * (n > 0 ? n : 1));
    if (fread(p, sizeof(double), n, f) != (size_t)n) { fprintf(stderr, "short input\n"); exit(2); }
    return p;
}

/* plant parameters */
static double I_, MGS, VISC, COUL, CV, BIAS;

static inline double accel(double td_t, double g, double w, double u) {
    double gravity = -MGS * sin(g);
    double td = VISC * w + COUL * tanh(w / CV) + BIAS + td_t;
    return (u - gravity - td) / I_;
}

int main(int argc, char **argv) {
    if (argc != 4) { fprintf(stderr, "usage: floor IN OUT REPEATS\n"); return 2; }
    FILE *f = fopen(argv[1], "rb");
    long hdr[4];
    if (!f || fread(hdr, sizeof(long), 4, f) != 4) { fprintf(stderr, "bad input\n"); return 2; }
    long N = hdr[0], T = hdr[1], method = hdr[2], S = hdr[3];
    double *sc = read_doubles(f, 11);
    double dt = sc[0];
    I_ = sc[1]; MGS = sc[2]; VISC = sc[3]; COUL = sc[4]; CV = sc[5]; BIAS = sc[6];
    double l20 = sc[7], l21 = sc[8], l30 = sc[9], l31 = sc[10];
    double *yd = read_doubles(f, (N + 1) * 2);
    double *L = read_doubles(f, N * 2);
    double *lam = read_doubles(f, N);
    double *x0 = read_doubles(f, T * 2);
    double *noise = read_doubles(f, T * (N + 1) * 2);
    double *tab = read_doubles(f, N * S * 3);
    fclose(f);
    int R = atoi(argv[3]);
    double *uf = malloc(sizeof(double) * N), *ub = malloc(sizeof(double) * N);
    double *e = malloc(sizeof(double) * (N + 1) * 2), *mse = malloc(sizeof(double) * T * 2);
    double *times = malloc(sizeof(double) * R), *cpu = malloc(sizeof(double) * R);
    double h = dt / S;
    for (int rep = 0; rep < R; rep++) {
        double t_start = now(), c_start = cpu_now();
        memset(uf, 0, sizeof(double) * N);
        for (long i = 0; i < T; i++) {
            double g = x0[2 * i], w = x0[2 * i + 1], z = 0.0;
            const double *v = noise + i * (N + 1) * 2;
            for (long k = 0; k < N; k++) {
                double e0 = yd[2 * k] - (g + v[2 * k]), e1 = yd[2 * k + 1] - (w + v[2 * k + 1]);
                e[2 * k] = e0; e[2 * k + 1] = e1;
                double b = z + (e0 * l20 + e1 * l21);
                z = e0 * l30 + e1 * l31;
                double u = uf[k] + b;
                ub[k] = b;
                const double *r = tab + k * S * 3;
                if (method == 0) {
                    double a = accel(r[0], g, w, u);
                    double gn = g + dt * w;
                    w = w + dt * a; g = gn;
                } else {
                    for (long s = 0; s < S; s++, r += 3) {
                        double k1g = w, k1w = accel(r[0], g, w, u);
                        double k2g = w + 0.5 * h * k1w, k2w = accel(r[1], g + 0.5 * h * k1g, k2g, u);
                        double k3g = w + 0.5 * h * k2w, k3w = accel(r[1], g + 0.5 * h * k2g, k3g, u);
                        double k4g = w + h * k3w, k4w = accel(r[2], g + h * k3g, k4g, u);
                        g = g + (h / 6.0) * (k1g + 2.0 * k2g + 2.0 * k3g + k4g);
                        w = w + (h / 6.0) * (k1w + 2.0 * k2w + 2.0 * k3w + k4w);
                    }
                }
            }
            e[2 * N] = yd[2 * N] - (g + v[2 * N]);
            e[2 * N + 1] = yd[2 * N + 1] - (w + v[2 * N + 1]);
            double s0 = 0.0, s1 = 0.0;
            for (long k = 0; k <= N; k++) { s0 += e[2 * k] * e[2 * k]; s1 += e[2 * k + 1] * e[2 * k + 1]; }
            mse[2 * i] = s0 / (N + 1); mse[2 * i + 1] = s1 / (N + 1);
            for (long k = 0; k < N; k++)
                uf[k] = uf[k] + (L[2 * k] * e[2 * (k + 1)] + L[2 * k + 1] * e[2 * (k + 1) + 1]) + lam[k] * ub[k];
        }
        times[rep] = now() - t_start;
        cpu[rep] = cpu_now() - c_start;
    }
    /* latency of one controller step (u(k) from e(k): eq. 50 + eq. 17's u = u_f + u_b) */
    long M = 20000;
    double *lat = malloc(sizeof(double) * M);
    volatile double sink = 0.0;
    double z = 0.0;
    for (long k = 0; k < M; k++) {
        double e0 = 1e-3 * (k % 7), e1 = 1e-3 * (k % 5);
        double t0 = now();
        double b = z + (e0 * l20 + e1 * l21);
        z = e0 * l30 + e1 * l31;
        sink = uf[k % N] + b;
        lat[k] = now() - t0;
    }
    (void)sink;
    double *sorted = malloc(sizeof(double) * R);
    memcpy(sorted, times, sizeof(double) * R);
    qsort(sorted, R, sizeof(double), cmp);
    qsort(cpu, R, sizeof(double), cmp);
    qsort(lat, M, sizeof(double), cmp);
    FILE *o = fopen(argv[2], "w");
    fprintf(o, "%.17g %.17g %.17g %.17g %.17g\n", sorted[0], sorted[R / 2], lat[M / 2], lat[(long)(0.99 * M)], cpu[0]);
    for (long i = 0; i < T; i++) fprintf(o, "%.17g %.17g\n", mse[2 * i], mse[2 * i + 1]);
    fclose(o);
    return 0;
}
"""


@dataclass(frozen=True)
class FloorResult:
    """Timings of the C loop (s; ``best_cpu``: the shortest in CPU time) and its MSE per trial ``(T, 2)``."""

    best: float
    best_cpu: float
    median: float
    step_median: float
    step_p99: float
    mse: np.ndarray
    compiler: str


def build() -> tuple[Path, str]:
    """Write and compile ``floor.c`` (``cc -O2``); returns the program and the compiler's version line."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise RuntimeError("no C compiler (cc) on PATH: the C floor needs one")
    BUILD.mkdir(parents=True, exist_ok=True)
    src = BUILD / "floor.c"
    src.write_text(SOURCE, encoding="utf-8")
    exe = BUILD / "floor"
    subprocess.run([cc, "-O2", "-o", str(exe), str(src), "-lm"], check=True)
    version = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout.splitlines()[0]
    return exe, version


def run(
    exe: Path,
    *,
    method: int,
    substeps: int,
    dt: float,
    plant_row: np.ndarray,
    L2: np.ndarray,
    L3: np.ndarray,
    y_d: np.ndarray,
    L: np.ndarray,
    lam: np.ndarray,
    x0: np.ndarray,
    noise: np.ndarray,
    td_table: np.ndarray,
    repeats: int,
    compiler: str,
) -> FloorResult:
    """Run the C floor on one run's inputs, ``repeats`` times."""
    n, trials = lam.shape[0], x0.shape[0]
    inp = BUILD / "floor_in.bin"
    out = BUILD / "floor_out.txt"
    with inp.open("wb") as fh:
        fh.write(struct.pack("4l", n, trials, method, substeps))
        scalars = np.concatenate([[dt], plant_row[:6], L2, L3]).astype(np.float64)
        for arr in (scalars, y_d, L, lam, x0, noise, td_table):
            fh.write(np.ascontiguousarray(arr, dtype=np.float64).tobytes())
    subprocess.run([str(exe), str(inp), str(out), str(repeats)], check=True)
    lines = out.read_text().split("\n")
    best, median, step_median, step_p99, best_cpu = (float(x) for x in lines[0].split())
    mse = np.array([[float(x) for x in line.split()] for line in lines[1 : 1 + trials]])
    return FloorResult(best, best_cpu, median, step_median, step_p99, mse, compiler)
