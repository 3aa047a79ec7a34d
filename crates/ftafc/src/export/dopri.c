/* Dormand-Prince 5(4) with step-size control (Hairer, Norsett, Wanner, Solving ODEs I, II.5),
   the integrator of ftafc's sampled loop: the plant alone, with the held u, between samples. */

static const double ft_c[7] = {0.0, 0.2, 0.3, 0.8, 8.0 / 9.0, 1.0, 1.0};
static const double ft_a[7][6] = {
    {0.0, 0.0, 0.0, 0.0, 0.0, 0.0},
    {0.2, 0.0, 0.0, 0.0, 0.0, 0.0},
    {3.0 / 40.0, 9.0 / 40.0, 0.0, 0.0, 0.0, 0.0},
    {44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0, 0.0, 0.0, 0.0},
    {19372.0 / 6561.0, -25360.0 / 2187.0, 64448.0 / 6561.0, -212.0 / 729.0, 0.0, 0.0},
    {9017.0 / 3168.0, -355.0 / 33.0, 46732.0 / 5247.0, 49.0 / 176.0, -5103.0 / 18656.0, 0.0},
    {35.0 / 384.0, 0.0, 500.0 / 1113.0, 125.0 / 192.0, -2187.0 / 6784.0, 11.0 / 84.0}};
/* Fifth-order weights minus the embedded fourth-order ones. */
static const double ft_e[7] = {71.0 / 57600.0, 0.0, -71.0 / 16695.0, 71.0 / 1920.0,
                               -17253.0 / 339200.0, 22.0 / 525.0, -1.0 / 40.0};

/* One step of size h from (t, y): the new state and the scaled RMS error; 0 if a stage's
   rates are not finite. */
static int ft_step(PREFIX_loop *L, double t, const double y[FT_N], double h, double y1[FT_N], double *err)
{
    double k[7][FT_N], ys[FT_N], e2 = 0;
    int s, i, j;
    if (!ft_rates(t, y, L->u, k[0])) return 0;
    for (s = 1; s < 7; ++s) {
        for (i = 0; i < FT_N; ++i) {
            double acc = 0;
            for (j = 0; j < s; ++j) acc += ft_a[s][j] * k[j][i];
            ys[i] = y[i] + h * acc;
        }
        if (!ft_rates(t + ft_c[s] * h, ys, L->u, k[s])) return 0;
    }
    L->evaluations += 7;
    for (i = 0; i < FT_N; ++i) {
        double e = 0, sc, r;
        for (s = 0; s < 7; ++s) e += ft_e[s] * k[s][i];
        sc = FT_ATOL + FT_RTOL * fmax(fabs(y[i]), fabs(ys[i]));
        r = h * e / sc;
        e2 += r * r;
        y1[i] = ys[i];
    }
    *err = sqrt(e2 / FT_N);
    return 1;
}

/* From (L->t, L->x) to t_end exactly by accepted steps, checking the state after each. */
static int ft_advance(PREFIX_loop *L, double t_end)
{
    const double tiny = 4.0 * 2.220446049250313e-16;
    double t = L->t, y[FT_N];
    int i;
    for (i = 0; i < FT_N; ++i) y[i] = L->x[i];
    if (L->h <= 0 || !isfinite(L->h)) L->h = t_end - t;
    while (t < t_end) {
        const double remaining = t_end - t;
        double h = fmin(L->h, remaining), y1[FT_N], err, fac;
        if (remaining - h < 1e-3 * h) h = remaining;
        if (h <= tiny * fmax(fabs(t), 1.0) && h < remaining) {
            return ft_stop(L, UPPER_STEP_SIZE_UNDERFLOW, 0, t);
        }
        if (!ft_step(L, t, y, h, y1, &err)) {
            if (h <= tiny * fmax(fabs(t), 1.0)) return ft_stop(L, UPPER_NON_FINITE, 10, t);
            L->rejected += 1;
            L->h = 0.25 * h;
            continue;
        }
        fac = err == 0 ? 5.0 : fmin(fmax(0.9 * pow(err, -0.2), 0.2), 5.0);
        if (err <= 1.0 && isfinite(err)) {
            const double t1 = h == remaining ? t_end : t + h;
            int32_t index = 0;
            const int st = ft_check(t1, y1, &index);
            if (st != UPPER_OK) {
                for (i = 0; i < FT_N; ++i) L->x[i] = y1[i];
                L->t = t1;
                return ft_stop(L, st, index, t1);
            }
            L->steps += 1;
            t = t1;
            for (i = 0; i < FT_N; ++i) y[i] = y1[i];
            if (h == remaining && h < L->h) {
                L->h = fmax(L->h, h * fac);
            } else {
                L->h = h * fac;
            }
        } else {
            L->rejected += 1;
            L->h = h * (isfinite(err) ? fmin(fac, 1.0) : 0.25);
        }
    }
    L->t = t_end;
    for (i = 0; i < FT_N; ++i) L->x[i] = y[i];
    return UPPER_OK;
}

