/* Helpers of the generated controller (written by ftafc; part of every export). */

/* x^b by repeated squaring (the order of operations of Rust's f64::powi). */
static FT_REAL ft_powi(FT_REAL a, int b)
{
    const int recip = b < 0;
    FT_REAL r = 1;
    for (;;) {
        if (b & 1) {
            r *= a;
        }
        b /= 2;
        if (b == 0) {
            break;
        }
        a *= a;
    }
    return recip ? 1 / r : r;
}

static FT_REAL ft_min(FT_REAL a, FT_REAL b) { return b < a ? b : a; }
static FT_REAL ft_max(FT_REAL a, FT_REAL b) { return b > a ? b : a; }

/* atanh(w) as 0.5 log1p(2w / (1 - w)) (as Rust's f64::atanh). */
static FT_REAL ft_atanh(FT_REAL w) { return (FT_REAL)0.5 * FT_LOG1P((2 * w) / (1 - w)); }

/* A(w) = atanh(w)/w with A(0) = 1: its Taylor series below |w| = 0.1. */
static FT_REAL ft_atanh_over0(FT_REAL w)
{
    if (FT_FABS(w) < (FT_REAL)0.1) {
        const FT_REAL w2 = w * w;
        FT_REAL acc = (FT_REAL)(1.0 / 25.0);
        int m;
        for (m = 11; m >= 0; --m) {
            acc = acc * w2 + (FT_REAL)(1.0 / (double)(2 * m + 1));
        }
        return acc;
    }
    return ft_atanh(w) / w;
}

/* The k-th derivative of A(w): the series differentiated term by term below |w| = 1/2,
   Leibniz's rule on atanh(w) (1/w) beyond. */
static FT_REAL ft_atanh_over(FT_REAL w, int k)
{
    FT_REAL s = 0, binom = 1;
    int j;
    if (k == 0) {
        return ft_atanh_over0(w);
    }
    if (FT_FABS(w) < (FT_REAL)0.5) {
        const int m0 = (k + 1) / 2, p0 = 2 * m0;
        FT_REAL falling = 1, term, sum, w2 = w * w;
        int m = m0;
        for (j = 0; j < k; ++j) {
            falling *= (FT_REAL)(p0 - j);
        }
        term = falling * ft_powi(w, p0 - k) / (FT_REAL)(p0 + 1);
        sum = term;
        for (;;) {
            const FT_REAL a = (FT_REAL)(2 * m + 2), b = (FT_REAL)(2 * m + 1);
            term *= w2 * a * b / ((a - (FT_REAL)k) * (b - (FT_REAL)k)) * b / (a + 1);
            sum += term;
            m += 1;
            if ((FT_FABS(term) <= FT_SERIES_TOL * FT_FABS(sum) && m > m0 + k) || m > 200) {
                return sum;
            }
        }
    }
    for (j = 0; j <= k; ++j) {
        FT_REAL f, g, fi = 1, fj = 1;
        const int i = k - j;
        int q;
        for (q = 1; q <= i; ++q) {
            fi *= (FT_REAL)q;
        }
        if (j == 0) {
            f = ft_atanh(w);
        } else {
            const FT_REAL sign = (j - 1) % 2 == 0 ? 1 : -1;
            for (q = 1; q <= j - 1; ++q) {
                fj *= (FT_REAL)q;
            }
            f = fj / 2 * (ft_powi(1 - w, -j) + sign * ft_powi(1 + w, -j));
        }
        g = (i % 2 == 0 ? 1 : -1) * fi * ft_powi(w, -(i + 1));
        s += binom * f * g;
        binom = binom * (FT_REAL)(k - j) / (FT_REAL)(j + 1);
    }
    return s;
}
