/* The paper's loop in plain C99, the baseline of experiments/bench_evaluator.py.

   An ideal PID, u = Kp e + Ki int e + Kd de/dt, on G(s) = exp(-L s) / (s + 1)
   under a unit setpoint step at t = 0, e = 1 - y; per controller the five
   indices of pidjax's default ("integral") convention over [0, T],
   T = (n_samples - 1) dt: MSE = ISE / T, IAE = int |e|, ISE = int e^2,
   ITAE = int t |e|, ITSE = int t e^2, in that order (pidjax.INDEX_NAMES).

   Both loops run the classical Runge-Kutta scheme at h = dt / substeps, one
   controller at a time, and integrate the indices along with the state: per
   step Simpson's rule on e^2 and t e^2 from e at both ends and at the
   midpoint (the cubic Hermite interpolant of the state there), and |e|,
   t |e| exactly on the quadratic through those three values, split at its
   roots where they change sign. Every part is fourth order in h.

   A response that leaves |y| <= 1e6 stops and gets 1e10 in every index,
   pidjax's UNSTABLE_PENALTY: the loop has diverged.

   Build: cc -O3 -std=c99 -fPIC -shared pid_loop.c -o libpid_loop.so -lm */

#include <math.h>
#include <stdlib.h>
#include <string.h>

#define N_INDICES 5
#define PENALTY 1e10
#define DIVERGED 1e6

/* The paper's eq. 7: exp(-L s) ~ M(-L s) / M(L s), M(x) = 1 + A1 x + A2 x^2. */
#define A1 0.49
#define A2 0.0954

/* Running integrals over [0, t] of e^2, t e^2, |e| and t |e|. */
typedef struct {
    double ise, itse, iae, itae;
} sums;

/* One step [t0, t0 + h] with e0, em, e1 the error at its start (right
   limit), midpoint and end (left limit). */
static void accumulate(sums *s, double t0, double h, double e0, double em, double e1) {
    double tm = t0 + 0.5 * h, t1 = t0 + h;
    s->ise += h / 6.0 * (e0 * e0 + 4.0 * em * em + e1 * e1);
    s->itse += h / 6.0 * (t0 * e0 * e0 + 4.0 * tm * em * em + t1 * e1 * e1);
    /* q(x) = e0 + b x + c x^2 on x in [0, 1], the quadratic through the
       three values. */
    double b = -3.0 * e0 + 4.0 * em - e1, c = 2.0 * e0 - 4.0 * em + 2.0 * e1;
    int one_sign = (e0 < 0.0) == (em < 0.0) && (em < 0.0) == (e1 < 0.0);
    if (one_sign && c != 0.0) {
        /* Three values of one sign, and yet q can dip across zero between
           them (1, 0.001, 10): its extremum decides. */
        double vertex = -b / (2.0 * c);
        if (vertex > 0.0 && vertex < 1.0) {
            double extremum = e0 + vertex * (b + c * vertex);
            one_sign = extremum == 0.0 || (extremum < 0.0) == (em < 0.0);
        }
    }
    if (one_sign) {
        /* Simpson's rule is exact for q and t q. */
        s->iae += h / 6.0 * (fabs(e0) + 4.0 * fabs(em) + fabs(e1));
        s->itae += h / 6.0 * (t0 * fabs(e0) + 4.0 * tm * fabs(em) + t1 * fabs(e1));
        return;
    }
    /* The roots of q inside cut the step into pieces of one sign, each
       integrated by 2-point Gauss-Legendre, exact for q and x q. */
    double cuts[4] = {0.0, 1.0, 1.0, 1.0};
    int n_cuts = 1;
    double disc = b * b - 4.0 * c * e0;
    if (disc > 0.0) {
        /* The stable pair of roots: no cancellation in either, and a vanishing
           c sends one to infinity (IEEE division), outside the step. */
        double q = -0.5 * (b + copysign(sqrt(disc), b));
        double r1 = q / c, r2 = e0 / q;
        if (r1 > r2) {
            double swap = r1;
            r1 = r2;
            r2 = swap;
        }
        if (r1 > 0.0 && r1 < 1.0) cuts[n_cuts++] = r1;
        if (r2 > 0.0 && r2 < 1.0) cuts[n_cuts++] = r2;
    }
    cuts[n_cuts] = 1.0;
    const double node = 1.0 / sqrt(3.0);
    for (int k = 0; k < n_cuts; k++) {
        double mid = 0.5 * (cuts[k] + cuts[k + 1]), half = 0.5 * (cuts[k + 1] - cuts[k]);
        for (int side = -1; side <= 1; side += 2) {
            double x = mid + side * node * half;
            double value = fabs(e0 + x * (b + x * c));
            s->iae += h * half * value;
            s->itae += h * half * (t0 + x * h) * value;
        }
    }
}

static void finish(double *out, const sums *s, double horizon, int diverged) {
    if (diverged) {
        for (int k = 0; k < N_INDICES; k++) out[k] = PENALTY;
        return;
    }
    out[0] = s->ise / horizon;
    out[1] = s->iae;
    out[2] = s->ise;
    out[3] = s->itae;
    out[4] = s->itse;
}

/* The true dead time. With v = y + Kd y(t - L) the neutral loop becomes
   retarded: v' = -y + Kp e(t - L) + Ki z(t - L), z' = e, y = v - Kd y(t - L),
   and the setpoint impulse Kd delta(t) becomes a jump of Kd in v at t = L
   (as in tests/reference.py). The jumps of y, at multiples of L, fall on the
   grid when L is a whole number m of steps; the delayed signals are read at
   the nodes (both one-sided limits) and the midpoints of the steps m back,
   stored in rings of the last m + 1. The controller is off before t = 0:
   the rings start at zero, and node 0 holds e(0+) = 1 (so e is stored beside
   y: before t = 0 it is 0, not 1 - y).

   gains: n x 3 (Kp, Ki, Kd), row-major; indices: n x 5. Returns 0, or -1
   when L is not a whole number (>= 1) of steps dt / substeps, -2 when out
   of memory. */
int pid_dead_time(long n, const double *gains, double delay, double dt, long n_samples, long substeps,
                  double *indices) {
    if (substeps < 1 || n_samples < 2) return -1;
    double h = dt / (double)substeps;
    long m = lround(delay / h);
    if (m < 1 || fabs(m * h - delay) > 1e-9 * delay) return -1;
    long ring = m + 1, n_steps = (n_samples - 1) * substeps;
    double horizon = (n_samples - 1) * dt;
    /* Per node: y and e on both sides, z; per step: y, e and z at its midpoint. */
    double *store = malloc(8 * (size_t)ring * sizeof(double));
    if (!store) return -2;
    double *y_right = store, *y_left = store + ring, *e_right = store + 2 * ring, *e_left = store + 3 * ring;
    double *z_node = store + 4 * ring, *y_mid = store + 5 * ring, *e_mid = store + 6 * ring;
    double *z_mid = store + 7 * ring;
    for (long j = 0; j < n; j++) {
        double kp = gains[3 * j], ki = gains[3 * j + 1], kd = gains[3 * j + 2];
        memset(store, 0, 8 * (size_t)ring * sizeof(double));
        e_right[0] = 1.0;
        sums s = {0.0, 0.0, 0.0, 0.0};
        double v = 0.0, z = 0.0, e_start = 1.0;
        int diverged = 0;
        /* Ring slots: step i writes node i + 1 and the midpoint of step i, and
           reads node i - m (the slot node i + 1 then takes), node i + 1 - m and
           the midpoint of step i - m. */
        long now = 0, back = 1 % ring, back_end = 2 % ring;
        for (long i = 0; i < n_steps; i++) {
            double f0 = kp * e_right[back] + ki * z_node[back], yd0 = y_right[back];
            double fm = kp * e_mid[back] + ki * z_mid[back], ydm = y_mid[back];
            double f1 = kp * e_left[back_end] + ki * z_node[back_end], yd1 = y_left[back_end];
            double y, kv1, kz1, kv2, kz2, kv3, kz3, kv4, kz4;
            y = v - kd * yd0;
            kv1 = -y + f0, kz1 = 1.0 - y;
            y = v + 0.5 * h * kv1 - kd * ydm;
            kv2 = -y + fm, kz2 = 1.0 - y;
            y = v + 0.5 * h * kv2 - kd * ydm;
            kv3 = -y + fm, kz3 = 1.0 - y;
            y = v + h * kv3 - kd * yd1;
            kv4 = -y + f1, kz4 = 1.0 - y;
            double v_end = v + h / 6.0 * (kv1 + 2.0 * kv2 + 2.0 * kv3 + kv4);
            double z_end = z + h / 6.0 * (kz1 + 2.0 * kz2 + 2.0 * kz3 + kz4);
            double y_end = v_end - kd * yd1;
            /* Cubic Hermite midpoint from the slopes at both ends of the step. */
            double kv_end = -y_end + f1, kz_end = 1.0 - y_end;
            double v_half = 0.5 * (v + v_end) + h / 8.0 * (kv1 - kv_end);
            double z_half = 0.5 * (z + z_end) + h / 8.0 * (kz1 - kz_end);
            double y_half = v_half - kd * ydm;
            accumulate(&s, i * h, h, e_start, 1.0 - y_half, 1.0 - y_end);
            y_mid[now] = y_half, e_mid[now] = 1.0 - y_half, z_mid[now] = z_half;
            if (i + 1 == m) v_end += kd;
            v = v_end, z = z_end;
            /* Node i + 1 overwrites node i - m, read above for the last time. */
            double y_next = v - kd * y_right[back_end];
            y_left[back] = y_end, e_left[back] = 1.0 - y_end;
            y_right[back] = y_next, e_right[back] = 1.0 - y_next, z_node[back] = z;
            e_start = 1.0 - y_next;
            if (!(fabs(y_next) <= DIVERGED)) {
                diverged = 1;
                break;
            }
            now = back, back = back_end, back_end = back_end + 1 == ring ? 0 : back_end + 1;
        }
        finish(indices + N_INDICES * j, &s, horizon, diverged);
    }
    free(store);
    return 0;
}

/* Ascending polynomial product, degrees na - 1 and nb - 1. */
static void polymul(const double *a, int na, const double *b, int nb, double *out) {
    for (int k = 0; k < na + nb - 1; k++) out[k] = 0.0;
    for (int i = 0; i < na; i++)
        for (int k = 0; k < nb; k++) out[i + k] += a[i] * b[k];
}

/* x' of the canonical form under the unit step: x_k' = x_{k+1}, x_3' = 1 - a x. */
static void slope(const double *a, const double *x, double *out) {
    out[0] = x[1], out[1] = x[2], out[2] = x[3];
    out[3] = 1.0 - a[0] * x[0] - a[1] * x[1] - a[2] * x[2] - a[3] * x[3];
}

/* The paper's rational stand-in: T = C G D / (1 + C G D), C = (Kd s^2 + Kp s
   + Ki) / s, G = 1 / (s + 1), D = M(-L s) / M(L s), a biproper fourth-order
   transfer function; its controllable canonical form x' = A x + B, y = c x
   + d, from x(0) = 0 (the setpoint impulse is the feedthrough d, y(0+) = d).

   Arguments and returns as pid_dead_time; any delay > 0, -1 for L <= 0. */
int pid_dfr2(long n, const double *gains, double delay, double dt, long n_samples, long substeps, double *indices) {
    if (substeps < 1 || n_samples < 2 || !(delay > 0.0)) return -1;
    double h = dt / (double)substeps, horizon = (n_samples - 1) * dt;
    long n_steps = (n_samples - 1) * substeps;
    const double num_d[3] = {1.0, -A1 * delay, A2 * delay * delay};
    const double den_d[3] = {1.0, A1 * delay, A2 * delay * delay};
    const double lag[3] = {0.0, 1.0, 1.0};
    double open_den[5];
    polymul(lag, 3, den_d, 3, open_den);
    for (long j = 0; j < n; j++) {
        const double pid[3] = {gains[3 * j + 1], gains[3 * j], gains[3 * j + 2]};
        double num[5], a[4], c[4];
        polymul(pid, 3, num_d, 3, num);
        double lead = open_den[4] + num[4], d = num[4] / lead;
        for (int k = 0; k < 4; k++) {
            a[k] = (open_den[k] + num[k]) / lead;
            c[k] = num[k] / lead - d * a[k];
        }
        sums s = {0.0, 0.0, 0.0, 0.0};
        double x[4] = {0.0, 0.0, 0.0, 0.0}, e_start = 1.0 - d;
        int diverged = 0;
        /* The slope at the start of the step: the end's of the step before. */
        double k1[4] = {0.0, 0.0, 0.0, 1.0};
        for (long i = 0; i < n_steps; i++) {
            double k2[4], k3[4], k4[4], k_end[4], w[4], x_end[4], x_half[4];
            for (int k = 0; k < 4; k++) w[k] = x[k] + 0.5 * h * k1[k];
            slope(a, w, k2);
            for (int k = 0; k < 4; k++) w[k] = x[k] + 0.5 * h * k2[k];
            slope(a, w, k3);
            for (int k = 0; k < 4; k++) w[k] = x[k] + h * k3[k];
            slope(a, w, k4);
            for (int k = 0; k < 4; k++) x_end[k] = x[k] + h / 6.0 * (k1[k] + 2.0 * k2[k] + 2.0 * k3[k] + k4[k]);
            slope(a, x_end, k_end);
            for (int k = 0; k < 4; k++) x_half[k] = 0.5 * (x[k] + x_end[k]) + h / 8.0 * (k1[k] - k_end[k]);
            double y_half = d, y_end = d;
            for (int k = 0; k < 4; k++) y_half += c[k] * x_half[k], y_end += c[k] * x_end[k];
            accumulate(&s, i * h, h, e_start, 1.0 - y_half, 1.0 - y_end);
            for (int k = 0; k < 4; k++) x[k] = x_end[k], k1[k] = k_end[k];
            e_start = 1.0 - y_end;
            if (!(fabs(y_end) <= DIVERGED)) {
                diverged = 1;
                break;
            }
        }
        finish(indices + N_INDICES * j, &s, horizon, diverged);
    }
    return 0;
}
