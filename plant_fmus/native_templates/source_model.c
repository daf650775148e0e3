/* ---- signal source (model part): sine, piecewise-constant table, uniform noise ----
 *
 * The same signals as plant_fmus/runtime/source_slave.py, value for value:
 *   sine:  y(t) = offset + amplitude sin(omega t + phase)
 *   table: y(t) = values[i] for times[i] <= t < times[i+1] (a time within 1e-9
 *          relative before a breakpoint counts as at it), values[1] before times[1]
 *   noise: y(t) = amplitude w_k, t0 + k period <= t < t0 + (k+1) period,
 *          w_k = -1 + 2 U_k, U_k the k-th random() of CPython's random.Random(seed):
 *          MT19937 seeded by init_by_array with the 32-bit words of |seed|, and
 *          random() = (a 2^26 + b) / 2^53 with a, b the top 27 and 26 bits of two draws.
 * y is the value at the communication point: f(t0) after initialisation,
 * f(t + h) after fmi2DoStep(t, h).
 *
 * The generated configuration before this part defines SOURCE_KIND (1 sine,
 * 2 table, 3 noise), NTABLE, NREAL, START_VALUES, REAL_NAMES, TUNABLE and,
 * for the noise, SEED_START.
 */
#define KIND_SINE 1
#define KIND_TABLE 2
#define KIND_NOISE 3
#define SNAP 1e-9
#define MT_N 624
#define MT_M 397

typedef struct {
    double v[NREAL];
    double t;
    double t0;
    int t_set;
    int phase;
    int failed;
    int cache_valid; /* unused by sources; the FMI part resets it after a state restore */
    int seed;
    int rng_valid;
    long long k;
    double w;
    unsigned int mt_index;
    uint32_t mt[MT_N];
} ModelData;

#if SOURCE_KIND == KIND_NOISE
/* ---- MT19937 as in CPython's _randommodule.c (the algorithm of Matsumoto and Nishimura) ---- */
static void mt_init_genrand(ModelData *d, uint32_t s) {
    unsigned int i;
    d->mt[0] = s;
    for (i = 1; i < MT_N; i++) d->mt[i] = (uint32_t)(1812433253UL * (d->mt[i - 1] ^ (d->mt[i - 1] >> 30)) + i);
    d->mt_index = MT_N;
}

static void mt_seed(ModelData *d, int seed) {
    uint32_t key = (uint32_t)(seed < 0 ? -(long long)seed : (long long)seed);
    unsigned int i = 1, j = 0, k;
    mt_init_genrand(d, UINT32_C(19650218));
    for (k = MT_N; k; k--) { /* init_by_array with a key of one word */
        d->mt[i] = (uint32_t)((d->mt[i] ^ ((d->mt[i - 1] ^ (d->mt[i - 1] >> 30)) * UINT32_C(1664525))) + key + j);
        i++;
        j = 0;
        if (i >= MT_N) {
            d->mt[0] = d->mt[MT_N - 1];
            i = 1;
        }
    }
    for (k = MT_N - 1; k; k--) {
        d->mt[i] = (uint32_t)((d->mt[i] ^ ((d->mt[i - 1] ^ (d->mt[i - 1] >> 30)) * UINT32_C(1566083941))) - i);
        i++;
        if (i >= MT_N) {
            d->mt[0] = d->mt[MT_N - 1];
            i = 1;
        }
    }
    d->mt[0] = UINT32_C(0x80000000);
    d->mt_index = MT_N;
}

static uint32_t mt_next(ModelData *d) {
    static const uint32_t mag01[2] = {0x0U, 0x9908b0dfU};
    uint32_t y;
    if (d->mt_index >= MT_N) {
        int kk;
        for (kk = 0; kk < MT_N - MT_M; kk++) {
            y = (d->mt[kk] & 0x80000000U) | (d->mt[kk + 1] & 0x7fffffffU);
            d->mt[kk] = d->mt[kk + MT_M] ^ (y >> 1) ^ mag01[y & 0x1U];
        }
        for (; kk < MT_N - 1; kk++) {
            y = (d->mt[kk] & 0x80000000U) | (d->mt[kk + 1] & 0x7fffffffU);
            d->mt[kk] = d->mt[kk + (MT_M - MT_N)] ^ (y >> 1) ^ mag01[y & 0x1U];
        }
        y = (d->mt[MT_N - 1] & 0x80000000U) | (d->mt[0] & 0x7fffffffU);
        d->mt[MT_N - 1] = d->mt[MT_M - 1] ^ (y >> 1) ^ mag01[y & 0x1U];
        d->mt_index = 0;
    }
    y = d->mt[d->mt_index++];
    y ^= (y >> 11);
    y ^= (y << 7) & 0x9d2c5680U;
    y ^= (y << 15) & 0xefc60000U;
    y ^= (y >> 18);
    return y;
}

static double mt_random(ModelData *d) {
    uint32_t a = mt_next(d) >> 5, b = mt_next(d) >> 6;
    return ((double)a * 67108864.0 + (double)b) * (1.0 / 9007199254740992.0);
}
#endif

/* ---- the signal ---- */
static void update(ModelData *d, double t) {
    double *v = d->v;
#if SOURCE_KIND == KIND_SINE
    v[0] = v[4] + v[1] * sin(v[2] * t + v[3]);
#elif SOURCE_KIND == KIND_TABLE
    double y = v[1 + NTABLE], ts = t + SNAP * (1.0 + fabs(t));
    int i;
    for (i = 0; i < NTABLE; i++) {
        if (ts >= v[1 + i]) y = v[1 + NTABLE + i];
        else break;
    }
    v[0] = y;
#else
    double period = v[2];
    double kf = floor((t - d->t0) / period + SNAP);
    long long k = kf > 9e18 ? (long long)9e18 : kf < -9e18 ? (long long)-9e18 : (long long)kf;
    if (!d->rng_valid || k < d->k) {
        mt_seed(d, d->seed);
        d->rng_valid = 1;
        d->k = -1;
    }
    if (k > d->k) {
        long long n;
        double u = 0.0;
        if (k < 0) k = 0;
        for (n = d->k; n < k; n++) u = mt_random(d);
        d->w = -1.0 + 2.0 * u;
        d->k = k;
    }
    v[0] = v[1] * d->w;
#endif
}

/* Message describing the first invalid parameter, or NULL. */
static const char *check_parameters(const ModelData *d, char *msg, size_t n) {
#if SOURCE_KIND == KIND_TABLE
    int i;
    for (i = 1; i < NTABLE; i++)
        if (d->v[1 + i] < d->v[i]) {
            snprintf(msg, n, "table times are not nondecreasing (times[%d] = %.17g < times[%d] = %.17g); expected "
                     "times[1] <= times[2] <= ...", i + 1, d->v[1 + i], i, d->v[i]);
            return msg;
        }
#elif SOURCE_KIND == KIND_NOISE
    if (!(d->v[2] > 0.0)) {
        snprintf(msg, n, "parameter period = %.17g; expected a number > 0", d->v[2]);
        return msg;
    }
#else
    (void)d;
    (void)msg;
    (void)n;
#endif
    return NULL;
}

static void model_reset(ModelData *d) {
    memset(d, 0, sizeof *d);
    memcpy(d->v, START_VALUES, sizeof d->v);
    d->phase = PH_INSTANTIATED;
    d->k = -1;
#if SOURCE_KIND == KIND_NOISE
    d->seed = SEED_START;
#endif
    update(d, 0.0);
}

static int model_check(const ModelData *d) {
    int i;
    if (d->phase < PH_INSTANTIATED || d->phase > PH_TERMINATED) return 0;
    if ((d->t_set != 0 && d->t_set != 1) || (d->failed != 0 && d->failed != 1)) return 0;
    if ((d->rng_valid != 0 && d->rng_valid != 1) || d->mt_index > MT_N || d->k < -1) return 0;
    if (!isfinite(d->t) || !isfinite(d->t0) || !isfinite(d->w)) return 0;
    for (i = 0; i < NREAL; i++)
        if (!isfinite(d->v[i])) return 0;
    return 1;
}

static const char *model_real_name(vref_t vr) { return vr < NREAL ? REAL_NAMES[vr] : "?"; }

static int model_set_real(ModelData *d, vref_t vr, double value, char *msg, size_t n) {
    char buf[256];
    if (vr == 0) {
        snprintf(msg, n, "y is the output; expected a parameter");
        return 0;
    }
    if (d->phase == PH_STEP && !TUNABLE[vr]) {
        snprintf(msg, n, "%s is a fixed parameter, settable only before initialization ends; value ignored",
                 REAL_NAMES[vr]);
        return 0;
    }
    d->v[vr] = value;
    if (d->phase < PH_STEP && check_parameters(d, buf, sizeof buf) == NULL) {
        d->rng_valid = 0;
        update(d, d->t_set ? d->t : 0.0);
    }
    return 1;
}

static double model_get_real(ModelData *d, vref_t vr) { return d->v[vr]; }

static int model_set_integer(ModelData *d, vref_t vr, int value, char *msg, size_t n) {
#if SOURCE_KIND == KIND_NOISE
    if (vr == 3) {
        if (d->phase >= PH_STEP) {
            snprintf(msg, n, "seed is fixed: settable only before initialization ends; value ignored");
            return 0;
        }
        d->seed = value;
        d->rng_valid = 0;
        return 1;
    }
#endif
    (void)d;
    (void)value;
    snprintf(msg, n, "value reference %u is not an Integer variable of this FMU", vr);
    return 0;
}

static int model_get_integer(ModelData *d, vref_t vr, int *value) {
#if SOURCE_KIND == KIND_NOISE
    if (vr == 3) {
        *value = d->seed;
        return 1;
    }
#endif
    (void)d;
    (void)vr;
    (void)value;
    return 0;
}

static int model_exit_init(ModelData *d, char *msg, size_t n) {
    d->t0 = d->t_set ? d->t : 0.0;
    d->t = d->t0;
    d->t_set = 1;
    d->phase = PH_STEP;
    if (check_parameters(d, msg, n) != NULL) return 0;
    d->rng_valid = 0;
    update(d, d->t0);
    return 1;
}

static int model_do_step(ModelData *d, double t, double h, char *msg, size_t n) {
    if (check_parameters(d, msg, n) != NULL) return 0;
    update(d, t + h);
    return 1;
}
