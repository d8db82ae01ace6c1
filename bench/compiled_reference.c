/* The controller and exact allocation in C, for one benchmark only (bench/compiled.py).
 *
 * Not used in flight. It answers the question issue 17 leaves to the figures: how much would
 * an optional compiled kernel take off a tick? It transcribes, operation for operation and in
 * the same order, GeometricController.evaluate_flat on its usual path (diagonal J, Kp1 and Kd,
 * gravity along z) and the generated `exact` of hexa_offboard/allocation.py (x = P w with the
 * strict box check). Built with -ffp-contract=off (no fused multiply-adds, which Python never
 * does), IEEE double arithmetic gives the same bits; bench/compiled.py checks that on every
 * state before it times anything.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

static double m, kp2, k00, k11, k22, J00, J11, J22, D0, D1, D2, D3, D4, D5, Gz, half_trK;
#define MAX_ROTORS 12
static double P[MAX_ROTORS][6], lo_[MAX_ROTORS], hi_[MAX_ROTORS];
static int act_[MAX_ROTORS], nact = -1, nrot;

/* setup(constants 16-tuple, P rows, active rotor indices, lo, hi, n_rotors): everything is
   converted and checked into locals first, so a refused call leaves the previous set-up whole. */
static PyObject *setup(PyObject *self, PyObject *args) {
    PyObject *c, *Pl, *act, *lo, *hi;
    int n;
    if (!PyArg_ParseTuple(args, "O!O!O!O!O!i", &PyTuple_Type, &c, &PyList_Type, &Pl, &PyList_Type, &act,
                          &PyList_Type, &lo, &PyList_Type, &hi, &n))
        return NULL;
    Py_ssize_t na = PyList_GET_SIZE(act);
    if (PyTuple_GET_SIZE(c) != 16 || na > MAX_ROTORS || n < na || n > MAX_ROTORS || PyList_GET_SIZE(Pl) != na ||
        PyList_GET_SIZE(lo) != na || PyList_GET_SIZE(hi) != na) {
        PyErr_SetString(PyExc_ValueError, "setup: 16 constants, at most 12 rotors, one P row and limit per active rotor");
        return NULL;
    }
    double k[16], Pn[MAX_ROTORS][6], lon[MAX_ROTORS], hin[MAX_ROTORS];
    int actn[MAX_ROTORS];
    for (int i = 0; i < 16; i++) {
        k[i] = PyFloat_AsDouble(PyTuple_GET_ITEM(c, i));
        if (k[i] == -1.0 && PyErr_Occurred()) return NULL;
    }
    for (Py_ssize_t r = 0; r < na; r++) {
        PyObject *row = PyList_GET_ITEM(Pl, r);
        if (!PyList_Check(row) || PyList_GET_SIZE(row) != 6) {
            PyErr_SetString(PyExc_ValueError, "setup: P rows must be lists of 6");
            return NULL;
        }
        long idx = PyLong_AsLong(PyList_GET_ITEM(act, r));
        if (idx == -1 && PyErr_Occurred()) return NULL;
        if (idx < 0 || idx >= n) {
            PyErr_SetString(PyExc_ValueError, "setup: rotor index out of range");
            return NULL;
        }
        actn[r] = (int)idx;
        lon[r] = PyFloat_AsDouble(PyList_GET_ITEM(lo, r));
        if (lon[r] == -1.0 && PyErr_Occurred()) return NULL;
        hin[r] = PyFloat_AsDouble(PyList_GET_ITEM(hi, r));
        if (hin[r] == -1.0 && PyErr_Occurred()) return NULL;
        for (int j = 0; j < 6; j++) {
            Pn[r][j] = PyFloat_AsDouble(PyList_GET_ITEM(row, j));
            if (Pn[r][j] == -1.0 && PyErr_Occurred()) return NULL;
        }
    }
    double *dst[] = {&m, &kp2, &k00, &k11, &k22, &J00, &J11, &J22, &D0, &D1, &D2, &D3, &D4, &D5, &Gz, &half_trK};
    for (int i = 0; i < 16; i++) *dst[i] = k[i];
    for (Py_ssize_t r = 0; r < na; r++) {
        act_[r] = actn[r];
        lo_[r] = lon[r];
        hi_[r] = hin[r];
        for (int j = 0; j < 6; j++) P[r][j] = Pn[r][j];
    }
    nact = (int)na;
    nrot = n;
    Py_RETURN_NONE;
}

/* Unpack a tuple of n numbers into v (floats fast, anything float() takes otherwise). */
static int unpack(PyObject *t, double *v, Py_ssize_t n, const char *what) {
    if (!PyTuple_Check(t) || PyTuple_GET_SIZE(t) != n) {
        PyErr_Format(PyExc_TypeError, "%s must be a tuple of %zd numbers", what, n);
        return -1;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *o = PyTuple_GET_ITEM(t, i);
        v[i] = PyFloat_CheckExact(o) ? PyFloat_AS_DOUBLE(o) : PyFloat_AsDouble(o);
        if (v[i] == -1.0 && PyErr_Occurred()) return -1;
    }
    return 0;
}

static PyObject *evaluate_flat(PyObject *self, PyObject *const *a, Py_ssize_t n) {
    double x[18], q[24];
    if (nact < 0) return PyErr_Format(PyExc_RuntimeError, "setup() first");
    if (n != 2) return PyErr_Format(PyExc_TypeError, "evaluate_flat(x, r)");
    if (unpack(a[0], x, 18, "x") || unpack(a[1], q, 24, "r")) return NULL;
    double r00 = x[0], r01 = x[1], r02 = x[2], r10 = x[3], r11 = x[4], r12 = x[5], r20 = x[6], r21 = x[7], r22 = x[8];
    double px = x[9], py = x[10], pz = x[11], wx = x[12], wy = x[13], wz = x[14], bx = x[15], by = x[16], bz = x[17];
    double s00 = q[0], s01 = q[1], s02 = q[2], s10 = q[3], s11 = q[4], s12 = q[5], s20 = q[6], s21 = q[7], s22 = q[8];
    double qx = q[9], qy = q[10], qz = q[11], Wx = q[12], Wy = q[13], Wz = q[14], Vx = q[15], Vy = q[16], Vz = q[17];
    double Ax = q[18], Ay = q[19], Az = q[20], Lx = q[21], Ly = q[22], Lz = q[23];
    double e00 = s00 * r00 + s10 * r10 + s20 * r20;
    double e01 = s00 * r01 + s10 * r11 + s20 * r21;
    double e02 = s00 * r02 + s10 * r12 + s20 * r22;
    double e10 = s01 * r00 + s11 * r10 + s21 * r20;
    double e11 = s01 * r01 + s11 * r11 + s21 * r21;
    double e12 = s01 * r02 + s11 * r12 + s21 * r22;
    double e20 = s02 * r00 + s12 * r10 + s22 * r20;
    double e21 = s02 * r01 + s12 * r11 + s22 * r21;
    double e22 = s02 * r02 + s12 * r12 + s22 * r22;
    double ux = px - qx, uy = py - qy, uz = pz - qz;
    double dx = r00 * ux + r10 * uy + r20 * uz;
    double dy = r01 * ux + r11 * uy + r21 * uz;
    double dz = r02 * ux + r12 * uy + r22 * uz;
    double ox = e00 * Wx + e10 * Wy + e20 * Wz;
    double oy = e01 * Wx + e11 * Wy + e21 * Wz;
    double oz = e02 * Wx + e12 * Wy + e22 * Wz;
    double nx = e00 * Vx + e10 * Vy + e20 * Vz + oy * dz - oz * dy;
    double ny = e01 * Vx + e11 * Vy + e21 * Vz + oz * dx - ox * dz;
    double nz = e02 * Vx + e12 * Vy + e22 * Vz + ox * dy - oy * dx;
    double tex = wx - ox, tey = wy - oy, tez = wz - oz;
    double tvx = bx - nx, tvy = by - ny, tvz = bz - nz;
    double gx = e00 * Ax + e10 * Ay + e20 * Az;
    double gy = e01 * Ax + e11 * Ay + e21 * Az;
    double gz = e02 * Ax + e12 * Ay + e22 * Az;
    double cwx = gx - (tey * oz - tez * oy);
    double cwy = gy - (tez * ox - tex * oz);
    double cwz = gz - (tex * oy - tey * ox);
    double hx = J00 * wx, hy = J11 * wy, hz = J22 * wz;
    double jx = J00 * cwx, jy = J11 * cwy, jz = J22 * cwz;
    double px_ = k22 * e21 - k11 * e12;
    double py_ = k00 * e02 - k22 * e20;
    double pz_ = k11 * e10 - k00 * e01;
    double trKR = k00 * e00 + k11 * e11 + k22 * e22;
    double dwx = D0 * tex, dwy = D1 * tey, dwz = D2 * tez, dvx = D3 * tvx, dvy = D4 * tvy, dvz = D5 * tvz;
    double tau_x = wy * hz - wz * hy + jx - px_ - dwx;
    double tau_y = wz * hx - wx * hz + jy - py_ - dwy;
    double tau_z = wx * hy - wy * hx + jz - pz_ - dwz;
    double bgx = r20 * Gz, bgy = r21 * Gz, bgz = r22 * Gz;
    double f_x = m * (e00 * Lx + e10 * Ly + e20 * Lz + gy * dz - gz * dy + wy * tvz - wz * tvy + oy * bz - oz * by - bgx) - kp2 * dx - dvx;
    double f_y = m * (e01 * Lx + e11 * Ly + e21 * Lz + gz * dx - gx * dz + wz * tvx - wx * tvz + oz * bx - ox * bz - bgy) - kp2 * dy - dvy;
    double f_z = m * (e02 * Lx + e12 * Ly + e22 * Lz + gx * dy - gy * dx + wx * tvy - wy * tvx + ox * by - oy * bx - bgz) - kp2 * dz - dvz;
    double phi_rot = half_trK - trKR;
    double phi_trans = 0.5 * kp2 * (dx * dx + dy * dy + dz * dz);
    return Py_BuildValue("((dddddd)dd(dddddd))", tau_x, tau_y, tau_z, f_x, f_y, f_z, phi_rot, phi_trans,
                         tex, tey, tez, tvx, tvy, tvz);
}

/* exact(w0..w5): the thrusts as a list (0.0 for a failed rotor), or None if any is not
   strictly inside its limits (NaN included), as the generated Python does. */
static PyObject *exact(PyObject *self, PyObject *const *a, Py_ssize_t n) {
    double w[6], xs[MAX_ROTORS] = {0.0};
    if (nact < 0) return PyErr_Format(PyExc_RuntimeError, "setup() first");
    if (n != 6) return PyErr_Format(PyExc_TypeError, "exact takes 6 numbers");
    for (int j = 0; j < 6; j++) {
        w[j] = PyFloat_CheckExact(a[j]) ? PyFloat_AS_DOUBLE(a[j]) : PyFloat_AsDouble(a[j]);
        if (w[j] == -1.0 && PyErr_Occurred()) return NULL;
    }
    for (int k = 0; k < nact; k++) {
        double acc = P[k][0] * w[0];
        for (int j = 1; j < 6; j++) acc = acc + P[k][j] * w[j];
        if (!(lo_[k] < acc && acc < hi_[k])) Py_RETURN_NONE;
        xs[act_[k]] = acc;
    }
    PyObject *out = PyList_New(nrot);
    if (out == NULL) return NULL;
    for (int i = 0; i < nrot; i++) {
        PyObject *f = PyFloat_FromDouble(xs[i]);
        if (f == NULL) {
            Py_DECREF(out);
            return NULL;
        }
        PyList_SET_ITEM(out, i, f);
    }
    return out;
}

static PyMethodDef methods[] = {
    {"setup", setup, METH_VARARGS, "setup(constants, P, act, lo, hi, n_rotors)"},
    {"evaluate_flat", (PyCFunction)(void (*)(void))evaluate_flat, METH_FASTCALL, "evaluate_flat(x, r)"},
    {"exact", (PyCFunction)(void (*)(void))exact, METH_FASTCALL, "exact(w0, ..., w5)"},
    {NULL, NULL, 0, NULL}};
static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "compiled_reference", NULL, -1, methods};
PyMODINIT_FUNC PyInit_compiled_reference(void) { return PyModule_Create(&module); }
