/* One-corner car stepper in C: the substep arithmetic of rig.plant.linear.ScalarCornerCar.
 *
 * ScalarCornerCar generates this arithmetic as Python code from the car's matrices; this
 * module runs the same algorithm on the same matrices, operation for operation in the same
 * order (sums left to right over the non-zero coefficients, no fused multiply-add), so its
 * results are bit-identical to the generated code (the sign bit of a NaN result aside, which
 * nothing downstream reads: the codec refuses NaN), which stays the reference and the
 * fallback where this module is not built. tests/test_plant_stepper.py compares the two.
 *
 * Stepper(M, gf, tgf, ginv, liftoff, static_force, kt, gap, C):
 *   M      (n+2) rows of n+2 coefficients: [X_free; v_free; tc] = M [x; s; l]
 *   gf     n coefficients: x = X_free + gf f
 *   tgf    tyre compression change per N of Coulomb force
 *   ginv   1 / G, G = -J Gf (relative velocity change per N, negated)
 *   liftoff, static_force (= -static load [N]), kt [N/m], gap [m]: tyre lift-off model
 *   C      output rows over [x; s; f; l]
 * step(x, s, Fa, Fb, N, tc, l) -> ([x'], f, tc', l'); out(x, s, f, l) -> [outputs]
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#define MAX_COLS 64

typedef struct {
    int len;
    int *col;
    double *coef;
} Row; /* the non-zero coefficients of one row, in column order */

typedef struct {
    PyObject_HEAD
    int n;        /* states */
    int n_out;    /* output rows */
    Row *m;       /* n + 2 rows over [x; s; l] */
    Row *c;       /* n_out rows over [x; s; f; l] */
    double *lcol; /* column l of M (the lift-off force), n + 2 values */
    double *gf;   /* n */
    double tgf, ginv, static_force, kt, gap;
    int liftoff;
    int init_called;
} Stepper;

static void free_rows(Row *rows, int count) {
    if (!rows) return;
    for (int i = 0; i < count; i++) {
        PyMem_Free(rows[i].col);
        PyMem_Free(rows[i].coef);
    }
    PyMem_Free(rows);
}

static void Stepper_dealloc(Stepper *self) {
    free_rows(self->m, self->n + 2);  /* NULL unless init completed */
    free_rows(self->c, self->n_out);
    PyMem_Free(self->lcol);
    PyMem_Free(self->gf);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

/* A sequence of floats into out[0..want-1]; -1 with an error set unless it has want items. */
static int floats(PyObject *seq, double *out, Py_ssize_t want, const char *what) {
    PyObject *fast = PySequence_Fast(seq, what);
    if (!fast) return -1;
    if (PySequence_Fast_GET_SIZE(fast) != want) {
        PyErr_Format(PyExc_ValueError, "%s: %zd values, expected %zd", what, PySequence_Fast_GET_SIZE(fast), want);
        Py_DECREF(fast);
        return -1;
    }
    for (Py_ssize_t i = 0; i < want; i++) {
        out[i] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(fast, i));
        if (out[i] == -1.0 && PyErr_Occurred()) {
            Py_DECREF(fast);
            return -1;
        }
    }
    Py_DECREF(fast);
    return 0;
}

/* Rows (a sequence of `min_rows` to `max_rows` sequences of `cols` floats) as sparse rows,
 * their count in *count and column keep_index of each in keep_col (if not NULL, room for
 * max_rows); NULL with an error set. */
static Row *sparse_rows(PyObject *obj, const char *what, int cols, int min_rows, int max_rows, int *count,
                        double *keep_col, int keep_index) {
    PyObject *fast = PySequence_Fast(obj, "rows must be a sequence");
    if (!fast) return NULL;
    Py_ssize_t nrows = PySequence_Fast_GET_SIZE(fast);
    if (nrows < min_rows || nrows > max_rows) {
        if (min_rows == max_rows)
            PyErr_Format(PyExc_ValueError, "Stepper: %s has %zd rows, expected %d", what, nrows, min_rows);
        else
            PyErr_Format(PyExc_ValueError, "Stepper: %s has %zd rows (%d to %d)", what, nrows, min_rows, max_rows);
        Py_DECREF(fast);
        return NULL;
    }
    Row *rows = PyMem_Calloc(nrows ? nrows : 1, sizeof(Row));
    double vals[MAX_COLS];
    if (!rows) {
        Py_DECREF(fast);
        PyErr_NoMemory();
        return NULL;
    }
    for (Py_ssize_t r = 0; r < nrows; r++) {
        if (floats(PySequence_Fast_GET_ITEM(fast, r), vals, cols, "row") < 0) goto fail;
        if (keep_col) keep_col[r] = vals[keep_index];
        int nz = 0;
        for (int k = 0; k < cols; k++) nz += vals[k] != 0.0;
        rows[r].col = PyMem_Malloc((nz ? nz : 1) * sizeof(int));
        rows[r].coef = PyMem_Malloc((nz ? nz : 1) * sizeof(double));
        if (!rows[r].col || !rows[r].coef) {
            PyErr_NoMemory();
            goto fail;
        }
        rows[r].len = 0;
        for (int k = 0; k < cols; k++) {
            if (vals[k] != 0.0) {
                rows[r].col[rows[r].len] = k;
                rows[r].coef[rows[r].len++] = vals[k];
            }
        }
    }
    Py_DECREF(fast);
    *count = (int)nrows;
    return rows;
fail:
    free_rows(rows, (int)nrows);
    Py_DECREF(fast);
    return NULL;
}

/* sum of coef * v[col], left to right from the first term, as the generated `_lin` code */
static inline double lin(const Row *row, const double *v) {
    if (row->len == 0) return 0.0;
    double acc = row->coef[0] * v[row->col[0]];
    for (int k = 1; k < row->len; k++) acc = acc + row->coef[k] * v[row->col[k]];
    return acc;
}

static int Stepper_init(Stepper *self, PyObject *args, PyObject *kwds) {
    PyObject *m_rows, *gf, *c_rows;
    int liftoff;
    if (self->init_called) { /* once only, also after a failed init (no half-built state to mend) */
        PyErr_SetString(PyExc_RuntimeError, "Stepper is already initialised");
        return -1;
    }
    self->init_called = 1;
    static char *kwlist[] = {"M", "gf", "tgf", "ginv", "liftoff", "static_force", "kt", "gap", "C", NULL};
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "OOddpdddO", kwlist, &m_rows, &gf, &self->tgf, &self->ginv,
                                     &liftoff, &self->static_force, &self->kt, &self->gap, &c_rows))
        return -1;
    self->liftoff = liftoff;
    Py_ssize_t n = PySequence_Size(gf);
    if (n < 0) return -1;
    if (n < 1 || n + 3 > MAX_COLS) {
        PyErr_Format(PyExc_ValueError, "Stepper: %zd states (1 to %d)", n, MAX_COLS - 3);
        return -1;
    }
    self->n = (int)n;
    self->gf = PyMem_Malloc(n * sizeof(double));
    self->lcol = PyMem_Malloc((n + 2) * sizeof(double));
    if (!self->gf || !self->lcol) {
        PyErr_NoMemory();
        return -1;
    }
    if (floats(gf, self->gf, n, "gf") < 0) return -1;
    int count = 0;
    Row *m = sparse_rows(m_rows, "M", (int)n + 2, (int)n + 2, (int)n + 2, &count, self->lcol, (int)n + 1);
    if (!m) return -1;
    self->c = sparse_rows(c_rows, "C", (int)n + 3, 0, MAX_COLS, &self->n_out, NULL, 0);
    if (!self->c) {
        free_rows(m, count);
        return -1;
    }
    self->m = m; /* set last: a Stepper with m is complete */
    return 0;
}

static PyObject *list_of(const double *v, int n) {
    PyObject *out = PyList_New(n);
    if (!out) return NULL;
    for (int i = 0; i < n; i++) {
        PyObject *f = PyFloat_FromDouble(v[i]);
        if (!f) {
            Py_DECREF(out);
            return NULL;
        }
        PyList_SET_ITEM(out, i, f);
    }
    return out;
}

/* 0 if `self` is initialised and called with `want` arguments, else -1 with an error set */
static int check_call(Stepper *self, Py_ssize_t nargs, Py_ssize_t want, const char *usage) {
    if (!self->m) {
        PyErr_SetString(PyExc_RuntimeError, "Stepper is not initialised");
        return -1;
    }
    if (nargs != want) {
        PyErr_SetString(PyExc_TypeError, usage);
        return -1;
    }
    return 0;
}

/* step(x, s, Fa, Fb, N, tc, l): N substeps, the loop of ScalarCornerCar's generated _step */
static PyObject *Stepper_step(Stepper *self, PyObject *const *args, Py_ssize_t nargs) {
    if (check_call(self, nargs, 7, "step(x, s, Fa, Fb, N, tc, l)") < 0) return NULL;
    const int n = self->n;
    double v[MAX_COLS], y[MAX_COLS];
    if (floats(args[0], v, n, "x") < 0) return NULL;
    double s = PyFloat_AsDouble(args[1]), Fa = PyFloat_AsDouble(args[2]), Fb = PyFloat_AsDouble(args[3]);
    long N = PyLong_AsLong(args[4]);
    double tc = PyFloat_AsDouble(args[5]), l = PyFloat_AsDouble(args[6]);
    if (PyErr_Occurred()) return NULL;
    const double st = self->static_force, kt = self->kt, gap = self->gap;
    double f = 0.0;
    v[n] = s;
    for (long k = 0; k < N; k++) {
        double F = Fa + ((double)k + 0.5) / (double)N * (Fb - Fa);
        if (self->liftoff) l = (-tc > gap) ? (st - kt * tc) : 0.0;
        v[n + 1] = l;
        for (int i = 0; i < n + 2; i++) y[i] = lin(&self->m[i], v);
        if (self->liftoff) { /* corrector: the lift-off force at mid-substep */
            double tm = 0.5 * (tc + y[n + 1]);
            double ln = (-tm > gap) ? (st - kt * tm) : 0.0;
            if (ln != l) {
                double d = ln - l;
                l = ln;
                for (int i = 0; i < n + 2; i++)
                    if (self->lcol[i] != 0.0) y[i] += self->lcol[i] * d;
            }
        }
        double fi = y[n] * self->ginv;
        f = fi > F ? F : (fi < -F ? -F : fi);
        for (int i = 0; i < n; i++) v[i] = self->gf[i] != 0.0 ? y[i] + self->gf[i] * f : y[i];
        tc = y[n + 1] + self->tgf * f;
    }
    PyObject *x = list_of(v, n);
    if (!x) return NULL;
    return Py_BuildValue("Nddd", x, f, tc, l);
}

/* out(x, s, f, l): the output rows over [x; s; f; l], as the generated _out */
static PyObject *Stepper_out(Stepper *self, PyObject *const *args, Py_ssize_t nargs) {
    if (check_call(self, nargs, 4, "out(x, s, f, l)") < 0) return NULL;
    const int n = self->n;
    double v[MAX_COLS], y[MAX_COLS];
    if (floats(args[0], v, n, "x") < 0) return NULL;
    for (int k = 1; k < 4; k++) v[n + k - 1] = PyFloat_AsDouble(args[k]);
    if (PyErr_Occurred()) return NULL;
    for (int r = 0; r < self->n_out; r++) y[r] = lin(&self->c[r], v);
    return list_of(y, self->n_out);
}

static PyMethodDef Stepper_methods[] = {
    {"step", (PyCFunction)(void (*)(void))Stepper_step, METH_FASTCALL,
     "step(x, s, Fa, Fb, N, tc, l) -> (x, f, tc, l): N substeps of the one-corner car"},
    {"out", (PyCFunction)(void (*)(void))Stepper_out, METH_FASTCALL, "out(x, s, f, l) -> outputs"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject StepperType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "rig.plant._corner.Stepper",
    .tp_basicsize = sizeof(Stepper),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "One-corner car substeps (see the module doc).",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Stepper_init,
    .tp_dealloc = (destructor)Stepper_dealloc,
    .tp_methods = Stepper_methods,
};

static struct PyModuleDef corner_module = {
    PyModuleDef_HEAD_INIT, "rig.plant._corner", "One-corner car stepper (see rig/plant/_corner.c).", -1, NULL,
};

PyMODINIT_FUNC PyInit__corner(void) {
    if (PyType_Ready(&StepperType) < 0) return NULL;
    PyObject *m = PyModule_Create(&corner_module);
    if (!m) return NULL;
    Py_INCREF(&StepperType);
    if (PyModule_AddObject(m, "Stepper", (PyObject *)&StepperType) < 0) {
        Py_DECREF(&StepperType);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
