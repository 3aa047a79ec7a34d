/* Example 1's plant driven by the exported controller of examples/board-1khz-tuned.toml:
 *
 *   ftafc export examples/board-1khz-tuned.toml --out out/board-c
 *   cc -std=c99 -O2 -I out/board-c examples/c/board_loop.c out/board-c/ftafc.c -lm -o board_loop
 *   ./board_loop
 *
 * The plant is integrated here by classical Runge-Kutta (20 steps per sample), standing in
 * for the real one; the board samples it every FTAFC_SAMPLE_TIME seconds, exactly. */

#include <math.h>
#include <stdint.h>
#include <stdio.h>

#include "ftafc.h"

/* x1' = 0.1 x1 + x2 + 0.5 cos t,  x2' = 0.1 x1 x2 - 0.2 x1 + (1 + x1^2) u + 0.5 cos 10t */
static void plant(double t, const double x[2], double u, double dx[2])
{
    dx[0] = 0.1 * x[0] + x[1] + 0.5 * cos(t);
    dx[1] = 0.1 * x[0] * x[1] - 0.2 * x[0] + (1 + x[0] * x[0]) * u + 0.5 * cos(10 * t);
}

static void rk4(double t, double x[2], double u, double h)
{
    double k1[2], k2[2], k3[2], k4[2], y[2];
    int i;
    plant(t, x, u, k1);
    for (i = 0; i < 2; ++i) y[i] = x[i] + h / 2 * k1[i];
    plant(t + h / 2, y, u, k2);
    for (i = 0; i < 2; ++i) y[i] = x[i] + h / 2 * k2[i];
    plant(t + h / 2, y, u, k3);
    for (i = 0; i < 2; ++i) y[i] = x[i] + h * k3[i];
    plant(t + h, y, u, k4);
    for (i = 0; i < 2; ++i) x[i] += h / 6 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]);
}

int main(void)
{
    const double ts = FTAFC_SAMPLE_TIME, t_end = 20.0;
    const uint64_t samples = (uint64_t)(t_end / ts + 0.5);
    double x[2] = {2.5, 0.1}, worst_after_t0 = 0;
    ftafc_state board;
    uint64_t k;
    int j;
    ftafc_init(&board);
    for (k = 0; k < samples; ++k) {
        const double t = (double)k * ts;
        ftafc_real xm[FTAFC_N], u;
        xm[0] = x[0];
        xm[1] = x[1];
        if (ftafc_step(&board, t, xm, &u) != FTAFC_OK) {
            printf("stopped at t = %.6f: status %d, index %d\n", t, (int)board.status,
                   (int)board.out.fault_index);
            return 1;
        }
        if (t > 10.0 / 3.0 && fabs(board.out.z[0]) > worst_after_t0) {
            worst_after_t0 = fabs(board.out.z[0]);
        }
        for (j = 0; j < 20; ++j) rk4(t + j * ts / 20, x, u, ts / 20);
    }
    printf("completed t = %.1f s: x = (%.6f, %.6f), max |z1| after T0 = %.4e, mu_t0 = %.6f\n",
           t_end, x[0], x[1], worst_after_t0, board.out.mu);
    return 0;
}
