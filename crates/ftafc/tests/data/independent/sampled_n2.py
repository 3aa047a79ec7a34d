"""An implementation of docs/method.md §2-4 and §5b for n = 2, separate from ftafc: written from
the method's text alone, with sympy for the exact partials of alpha_1, mpmath (40 digits) for the
control law, and scipy's DOP853 (rtol 1e-12) for the plant between samples. It writes the rows
that tests/it/independent.rs compares ftafc's sampled runs with: at every `output_step`, the
true state, the board's command and applied value, thetahat and zeta.

    python3 sampled_n2.py SCENARIO.toml OUT.csv      (needs sympy, scipy, numpy, mpmath)

Covered: known or unknown direction (Nussbaum), saturation, slew limit, one-sample delay,
quantization; not noise (ftafc's ChaCha8 stream is its own)."""
import sys, tomllib, math
import numpy as np, sympy as sp
from scipy.integrate import solve_ivp

sc = tomllib.load(open(sys.argv[1], "rb"))
pl, pf, ct, im = sc["plant"], sc["performance"], sc["controller"], sc["implementation"]
kc = sc["constraints"]["k"]
lam, m0, mT, tau = pf["lambda"], pf["mu0"], pf["mu_t0"], pf["tau"]
K, A, Bt, Sg = ct["k"], ct["a"], ct["beta"], ct["sigma"]
direction = ct.get("direction", "positive")
sign = {"positive": 1.0, "negative": -1.0, "unknown": 0.0}[direction]
p = ct.get("fuzzy", {}).get("centers_per_state", 5)
T0 = m0**lam / (lam * tau)

t, x1, x2, u = sp.symbols("t x1 x2 u")
loc = {"t": t, "x1": x1, "x2": x2, "u": u}
f = [sp.sympify(s.replace("^", "**"), locals=loc) for s in pl["f"]]
ydt = sp.sympify(sc["reference"]["y"].replace("^", "**"), locals=loc)
ydf = [sp.lambdify(t, sp.diff(ydt, t, j)) for j in range(4)]
ff = sp.lambdify((x1, x2, u), f)

def mu_der(tt, k):
    if tt >= T0:
        return mT if k == 0 else 0.0
    b = m0**lam - lam * tau * tt
    c = 1.0
    for m in range(k):
        c *= (1 / lam - m)
    return (mT if k == 0 else 0.0) + (-lam * tau) ** k * c * b ** (1 / lam - k)

def r_sym(xk, k):
    c = np.linspace(-kc[k], kc[k], p)
    w = 2 * kc[k] / (p - 1)
    g = [sp.exp(-(xk - cm) ** 2 / w**2) for cm in c]
    return sum(gi**2 for gi in g) / sum(g) ** 2

# signals of alpha_1
X1, Y0, Y1, M0, M1, TH1, X2, Y2, M2, TH2 = sp.symbols("X1 Y0 Y1 M0 M1 TH1 X2 Y2 M2 TH2")
z1 = X1 - Y0
e = sp.tan(sp.pi * z1 / (2 * M0))
vphi = sp.pi * (1 + e**2) / (2 * M0)
Phi = -M1 * (z1 / M0) * vphi
r1 = r_sym(X1, 0)
a1 = (-K[0] * e / vphi - TH1 * e * vphi * r1 / (2 * A[0] ** 2) - e * vphi * Y1**2 / 2
      - e * vphi - e * Phi**2 / (2 * vphi))
th1d = Bt[0] * e**2 * vphi**2 * r1 / (2 * A[0] ** 2) - Bt[0] * Sg[0] * TH1
kz1 = e * vphi
z2 = X2 - a1
c2 = (kc[1] ** 2 - X2**2) / kc[1] ** 2
kz2 = z2 / c2
rho = (kc[1] / z2) * (sp.atanh(X2 / kc[1]) - sp.atanh(a1 / kc[1]))
da = {s: sp.diff(a1, s) for s in (X1, Y0, Y1, M0, M1, TH1)}
br = (sp.Rational(1, 2) * (da[X1] * X2) ** 2 + da[X1] ** 2
      + sp.Rational(1, 2) * ((da[Y0] * Y1) ** 2 + (da[Y1] * Y2) ** 2)
      + sp.Rational(1, 2) * ((da[M0] * M1) ** 2 + (da[M1] * M2) ** 2)
      + sp.Rational(1, 2) * (da[TH1] * th1d) ** 2)
phi2 = kz2 + z2 * rho**2 * c2 * br
r2 = r_sym(X2, 1)
H2 = kz2 * r1 * r2 + z2 * rho**2 * c2 * da[X1] ** 2 * r1
B2 = K[1] * z2 + kz1**2 * z2 * c2 / 2 + phi2 + TH2 * H2 / (2 * A[1] ** 2)
th2d = Bt[1] * kz2 * H2 / (2 * A[1] ** 2) - Bt[1] * Sg[1] * TH2
args = (X1, X2, Y0, Y1, Y2, M0, M1, M2, TH1, TH2)
ZETA = sp.symbols("ZETA")
if direction == "unknown":
    uu = sp.exp(ZETA**2) * sp.cos(sp.pi * ZETA / 2) * B2
else:
    uu = sign * -B2
args = args + (ZETA,)
ctrl = sp.lambdify(args, [uu, th1d, th2d, a1, kz2 * B2], "mpmath")
import mpmath
mpmath.mp.dps = 40

def controller(tt, x, th, zeta):
    y = [ydf[j](tt) for j in range(3)]
    m = [mu_der(tt, j) for j in range(3)]
    vals = ctrl(x[0], x[1], y[0], y[1], y[2], m[0], m[1], m[2], th[0], th[1], zeta)
    return [float(v) for v in vals]

Ts = im["sample_time"]
umin, umax = im.get("u_min", -math.inf), im.get("u_max", math.inf)
delay = im.get("delay", 0) == "one-sample"
rate = im.get("u_rate", math.inf)
quant = im.get("quantization", [0.0, 0.0])
def q(v, r):
    if r == 0:
        return v
    w = v / r
    return r * math.copysign(math.floor(abs(w) + 0.5), w) + 0.0
t_end = sc["simulation"]["t_end"]
x = np.array(pl["initial_state"], float)
th = np.array(ct["theta0"], float)
N = int(round(t_end / Ts))
stride = int(round(sc["simulation"]["output_step"] / Ts))
prev = 0.0
zeta = ct.get("zeta0", 0.0)
rows = []
for k in range(N + 1):
    tk = k * Ts
    xm = [q(x[0], quant[0]), q(x[1], quant[1])]
    uk, d1, d2, a1v, zd = controller(tk, xm, th, zeta)
    v = min(max(min(max(uk, prev - rate * Ts), prev + rate * Ts), umin), umax)
    applied = prev if delay else v
    if k % stride == 0:
        rows.append((tk, x[0], x[1], uk, applied, th[0], th[1], zeta))
    if k == N:
        break
    th = th + Ts * np.array([d1, d2])
    if direction == "unknown":
        zeta = zeta + Ts * zd
    sol = solve_ivp(lambda s, y: ff(y[0], y[1], applied), (tk, tk + Ts), x, method="DOP853",
                    rtol=1e-12, atol=1e-14)
    x = sol.y[:, -1]
    prev = v
with open(sys.argv[2], "w") as out:
    out.write("t,x1,x2,u_cmd,u,theta1,theta2,zeta\n")
    for r in rows:
        out.write(",".join(repr(float(v)) for v in r) + "\n")
