/* Truncated Taylor series of FT_J coefficients (r[k] = f^(k)(t) / k!): the reference's
   derivatives, exactly as automatic differentiation gives them, from its expression. */

static void ft_j_copy(FT_REAL *r, const FT_REAL *a) { int k; for (k = 0; k < FT_J; ++k) r[k] = a[k]; }
static void ft_j_const(FT_REAL *r, FT_REAL c) { int k; r[0] = c; for (k = 1; k < FT_J; ++k) r[k] = 0; }
static void ft_j_neg(FT_REAL *r, const FT_REAL *a) { int k; for (k = 0; k < FT_J; ++k) r[k] = -a[k]; }
static void ft_j_add(FT_REAL *r, const FT_REAL *a, const FT_REAL *b) { int k; for (k = 0; k < FT_J; ++k) r[k] = a[k] + b[k]; }
static void ft_j_sub(FT_REAL *r, const FT_REAL *a, const FT_REAL *b) { int k; for (k = 0; k < FT_J; ++k) r[k] = a[k] - b[k]; }

static void ft_j_mul(FT_REAL *r, const FT_REAL *a, const FT_REAL *b)
{
    FT_REAL t[FT_J];
    int k, j;
    for (k = 0; k < FT_J; ++k) {
        FT_REAL s = 0;
        for (j = 0; j <= k; ++j) s += a[j] * b[k - j];
        t[k] = s;
    }
    ft_j_copy(r, t);
}

static void ft_j_div(FT_REAL *r, const FT_REAL *a, const FT_REAL *b)
{
    FT_REAL t[FT_J];
    int k, j;
    for (k = 0; k < FT_J; ++k) {
        FT_REAL s = a[k];
        for (j = 0; j < k; ++j) s -= t[j] * b[k - j];
        t[k] = s / b[0];
    }
    ft_j_copy(r, t);
}

/* r with r' = g a' and r(0) = v. */
static void ft_j_integral(FT_REAL *r, FT_REAL v, const FT_REAL *g, const FT_REAL *a)
{
    FT_REAL t[FT_J];
    int k, j;
    t[0] = v;
    for (k = 1; k < FT_J; ++k) {
        FT_REAL s = 0;
        for (j = 1; j <= k; ++j) s += (FT_REAL)j * a[j] * g[k - j];
        t[k] = s / (FT_REAL)k;
    }
    ft_j_copy(r, t);
}

static void ft_j_exp(FT_REAL *r, const FT_REAL *a)
{
    FT_REAL t[FT_J];
    int k, j;
    t[0] = FT_EXP(a[0]);
    for (k = 1; k < FT_J; ++k) {
        FT_REAL s = 0;
        for (j = 1; j <= k; ++j) s += (FT_REAL)j * a[j] * t[k - j];
        t[k] = s / (FT_REAL)k;
    }
    ft_j_copy(r, t);
}

static void ft_j_log(FT_REAL *r, const FT_REAL *a)
{
    FT_REAL t[FT_J];
    int k, j;
    t[0] = FT_LOG(a[0]);
    for (k = 1; k < FT_J; ++k) {
        FT_REAL s = 0;
        for (j = 1; j < k; ++j) s += (FT_REAL)j * t[j] * a[k - j];
        t[k] = (a[k] - s / (FT_REAL)k) / a[0];
    }
    ft_j_copy(r, t);
}

static void ft_j_log10(FT_REAL *r, const FT_REAL *a)
{
    int k;
    ft_j_log(r, a);
    for (k = 0; k < FT_J; ++k) r[k] /= (FT_REAL)2.302585092994046;
}

/* sin and cos (hyp = 0), sinh and cosh (hyp = 1) together. */
static void ft_j_trig(FT_REAL *s, FT_REAL *c, const FT_REAL *a, int hyp)
{
    int k, j;
    s[0] = hyp ? FT_SINH(a[0]) : FT_SIN(a[0]);
    c[0] = hyp ? FT_COSH(a[0]) : FT_COS(a[0]);
    for (k = 1; k < FT_J; ++k) {
        FT_REAL ss = 0, cc = 0;
        for (j = 1; j <= k; ++j) {
            ss += (FT_REAL)j * a[j] * c[k - j];
            cc += (FT_REAL)j * a[j] * s[k - j];
        }
        s[k] = ss / (FT_REAL)k;
        c[k] = (hyp ? cc : -cc) / (FT_REAL)k;
    }
}

static void ft_j_sin(FT_REAL *r, const FT_REAL *a) { FT_REAL c[FT_J]; ft_j_trig(r, c, a, 0); }
static void ft_j_cos(FT_REAL *r, const FT_REAL *a) { FT_REAL s[FT_J]; ft_j_trig(s, r, a, 0); }
static void ft_j_tan(FT_REAL *r, const FT_REAL *a) { FT_REAL s[FT_J], c[FT_J]; ft_j_trig(s, c, a, 0); ft_j_div(r, s, c); }
static void ft_j_sinh(FT_REAL *r, const FT_REAL *a) { FT_REAL c[FT_J]; ft_j_trig(r, c, a, 1); }
static void ft_j_cosh(FT_REAL *r, const FT_REAL *a) { FT_REAL s[FT_J]; ft_j_trig(s, r, a, 1); }
static void ft_j_tanh(FT_REAL *r, const FT_REAL *a) { FT_REAL s[FT_J], c[FT_J]; ft_j_trig(s, c, a, 1); ft_j_div(r, s, c); }

static void ft_j_sqrt(FT_REAL *r, const FT_REAL *a)
{
    FT_REAL t[FT_J];
    int k, j;
    t[0] = FT_SQRT(a[0]);
    for (k = 1; k < FT_J; ++k) {
        FT_REAL s = a[k];
        for (j = 1; j < k; ++j) s -= t[j] * t[k - j];
        t[k] = s / (2 * t[0]);
    }
    ft_j_copy(r, t);
}

/* g = 1 / (c0 + c2 a^2), or its square root with root = 1. */
static void ft_j_inverse_quadratic(FT_REAL *g, const FT_REAL *a, FT_REAL c0, FT_REAL c2, int root)
{
    FT_REAL q[FT_J], one[FT_J];
    int k;
    ft_j_mul(q, a, a);
    for (k = 0; k < FT_J; ++k) q[k] *= c2;
    q[0] += c0;
    if (root) ft_j_sqrt(q, q);
    ft_j_const(one, 1);
    ft_j_div(g, one, q);
}

static void ft_j_atan(FT_REAL *r, const FT_REAL *a) { FT_REAL g[FT_J]; ft_j_inverse_quadratic(g, a, 1, 1, 0); ft_j_integral(r, FT_ATAN(a[0]), g, a); }
static void ft_j_asin(FT_REAL *r, const FT_REAL *a) { FT_REAL g[FT_J]; ft_j_inverse_quadratic(g, a, 1, -1, 1); ft_j_integral(r, FT_ASIN(a[0]), g, a); }
static void ft_j_acos(FT_REAL *r, const FT_REAL *a)
{
    FT_REAL g[FT_J];
    int k;
    ft_j_inverse_quadratic(g, a, 1, -1, 1);
    for (k = 0; k < FT_J; ++k) g[k] = -g[k];
    ft_j_integral(r, FT_ACOS(a[0]), g, a);
}
static void ft_j_asinh(FT_REAL *r, const FT_REAL *a) { FT_REAL g[FT_J]; ft_j_inverse_quadratic(g, a, 1, 1, 1); ft_j_integral(r, FT_ASINH(a[0]), g, a); }
static void ft_j_acosh(FT_REAL *r, const FT_REAL *a) { FT_REAL g[FT_J]; ft_j_inverse_quadratic(g, a, -1, 1, 1); ft_j_integral(r, FT_ACOSH(a[0]), g, a); }
static void ft_j_atanh(FT_REAL *r, const FT_REAL *a) { FT_REAL g[FT_J]; ft_j_inverse_quadratic(g, a, 1, -1, 0); ft_j_integral(r, FT_ATANH(a[0]), g, a); }

static void ft_j_fabs(FT_REAL *r, const FT_REAL *a) { if (a[0] < 0) ft_j_neg(r, a); else ft_j_copy(r, a); }
static void ft_j_min(FT_REAL *r, const FT_REAL *a, const FT_REAL *b) { ft_j_copy(r, b[0] < a[0] ? b : a); }
static void ft_j_max(FT_REAL *r, const FT_REAL *a, const FT_REAL *b) { ft_j_copy(r, b[0] > a[0] ? b : a); }

static void ft_j_powi(FT_REAL *r, const FT_REAL *a, int p)
{
    FT_REAL acc[FT_J], base[FT_J];
    unsigned int e = p < 0 ? (unsigned int)(-(p + 1)) + 1u : (unsigned int)p;
    ft_j_const(acc, 1);
    ft_j_copy(base, a);
    while (e > 0) {
        if (e & 1u) ft_j_mul(acc, acc, base);
        e >>= 1;
        if (e > 0) ft_j_mul(base, base, base);
    }
    if (p < 0) {
        FT_REAL one[FT_J];
        ft_j_const(one, 1);
        ft_j_div(r, one, acc);
    } else {
        ft_j_copy(r, acc);
    }
}

/* a^p, constant p: k a0 r_k = sum_j (p j - (k - j)) a_j r_(k-j). */
static void ft_j_powf(FT_REAL *r, const FT_REAL *a, FT_REAL p)
{
    FT_REAL t[FT_J];
    int k, j;
    t[0] = FT_POW(a[0], p);
    for (k = 1; k < FT_J; ++k) {
        FT_REAL s = 0;
        for (j = 1; j <= k; ++j) s += (p * (FT_REAL)j - (FT_REAL)(k - j)) * a[j] * t[k - j];
        t[k] = s / ((FT_REAL)k * a[0]);
    }
    ft_j_copy(r, t);
}

static void ft_j_pow(FT_REAL *r, const FT_REAL *a, const FT_REAL *b)
{
    FT_REAL l[FT_J];
    ft_j_log(l, a);
    ft_j_mul(l, l, b);
    ft_j_exp(r, l);
    r[0] = FT_POW(a[0], b[0]);
}

/* atan2(a, b): r' = (b a' - a b') / (a^2 + b^2). */
static void ft_j_atan2(FT_REAL *r, const FT_REAL *a, const FT_REAL *b)
{
    FT_REAL da[FT_J], db[FT_J], num[FT_J], den[FT_J], tmp[FT_J], h[FT_J];
    int k;
    for (k = 0; k < FT_J; ++k) {
        da[k] = k + 1 < FT_J ? (FT_REAL)(k + 1) * a[k + 1] : 0;
        db[k] = k + 1 < FT_J ? (FT_REAL)(k + 1) * b[k + 1] : 0;
    }
    ft_j_mul(num, b, da);
    ft_j_mul(tmp, a, db);
    ft_j_sub(num, num, tmp);
    ft_j_mul(den, a, a);
    ft_j_mul(tmp, b, b);
    ft_j_add(den, den, tmp);
    ft_j_div(h, num, den);
    r[0] = FT_ATAN2(a[0], b[0]);
    for (k = 1; k < FT_J; ++k) r[k] = h[k - 1] / (FT_REAL)k;
}
