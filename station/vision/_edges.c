/* The per-frame kernel of station.vision.refine: a marker's four edges located at sub-pixel
 * precision, undistorted, fitted with lines and intersected, in one call.
 *
 * It computes exactly what refine._refine_numpy computes (the reference, and the fallback where
 * no compiler built this module), step for step and in the same order, so the two agree to
 * rounding (tests/vision/test_refine_kernel.py). It exists for speed alone: the numpy version
 * makes about a hundred small array calls a frame, whose Python overhead cost more CPU than the
 * arithmetic, and the tracking runs beside a decoder that keeps the machine's cores busy.
 *
 * Plain C and the buffer protocol; no numpy headers, so building it needs only a C compiler.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#define MAX_SAMPLES 64
#define MAX_OFFSETS 1024   /* 6 a pixel: an edge searched 85 px either way */
#define NOISE_FLOOR_LEVELS 4.0
#define PLATE_CLEARANCE_PX 2.0   /* refine.PLATE_CLEARANCE_PX */
#define MIN_REACH_PX 1.6         /* refine.MIN_REACH_PX */
#define PAIRED_CLEARANCE_PX 0.8  /* refine.PAIRED_CLEARANCE_PX */
#define PAIRED_MIN_REACH_PX 1.2

typedef struct {
    double fx, fy, cx, cy, k1, k2, p1, p2, k3;
} Lens;

static double bilinear(const unsigned char *img, Py_ssize_t stride, int w, int h, double x, double y)
{
    /* As refine._bilinear: clipped inside the image, truncation is floor after the clip. */
    if (x < 0.0) x = 0.0;
    if (x > w - 1.001) x = w - 1.001;
    if (y < 0.0) y = 0.0;
    if (y > h - 1.001) y = h - 1.001;
    Py_ssize_t x0 = (Py_ssize_t)x, y0 = (Py_ssize_t)y;
    double fx = x - (double)x0, fy = y - (double)y0;
    const unsigned char *row = img + y0 * stride + x0;
    double a = row[0], b = row[1], c = row[stride], d = row[stride + 1];
    double top = a + (b - a) * fx;
    return top + (c + (d - c) * fx - top) * fy;
}

static void distort(const Lens *k, double x, double y, double *xd, double *yd)
{
    double r2 = x * x + y * y;
    double radial = 1.0 + r2 * (k->k1 + r2 * (k->k2 + r2 * k->k3));
    *xd = x * radial + 2.0 * k->p1 * x * y + k->p2 * (r2 + 2.0 * x * x);
    *yd = y * radial + k->p1 * (r2 + 2.0 * y * y) + 2.0 * k->p2 * x * y;
}

/* Pixels -> ideal normalised coordinates, as Intrinsics.undistort: a dozen of OpenCV's
 * fixed-point steps as the start, then Newton's method to 1e-14 of a normalised unit. */
static void undistort(const Lens *k, int n, const double *px, double *out)
{
    for (int i = 0; i < n; i++) {
        double tx = (px[2 * i] - k->cx) / k->fx, ty = (px[2 * i + 1] - k->cy) / k->fy;
        double x = tx, y = ty;
        for (int j = 0; j < 12; j++) {   /* cv::undistortPoints' iteration */
            double r2 = x * x + y * y;
            double icdist = 1.0 / (1.0 + ((k->k3 * r2 + k->k2) * r2 + k->k1) * r2);
            double dx = 2.0 * k->p1 * x * y + k->p2 * (r2 + 2.0 * x * x);
            double dy = k->p1 * (r2 + 2.0 * y * y) + 2.0 * k->p2 * x * y;
            x = (tx - dx) * icdist;
            y = (ty - dy) * icdist;
        }
        if (!isfinite(x) || !isfinite(y)) {
            double r2 = tx * tx + ty * ty;
            double first = 1.0 + r2 * (k->k1 + r2 * (k->k2 + r2 * k->k3));
            x = tx / first;
            y = ty / first;
        }
        for (int j = 0; j < 30; j++) {
            double xx = x * x, yy = y * y, xy2 = 2.0 * x * y;
            double r2 = xx + yy;
            double radial = 1.0 + r2 * (k->k1 + r2 * (k->k2 + r2 * k->k3));
            double ex = x * radial + k->p1 * xy2 + k->p2 * (r2 + 2.0 * xx) - tx;
            double ey = y * radial + k->p1 * (r2 + 2.0 * yy) + k->p2 * xy2 - ty;
            if (fabs(ex) < 1e-14 && fabs(ey) < 1e-14) break;
            double dradial = k->k1 + r2 * (2.0 * k->k2 + 3.0 * k->k3 * r2);
            double j11 = radial + 2.0 * xx * dradial + 2.0 * k->p1 * y + 6.0 * k->p2 * x;
            double j12 = xy2 * dradial + 2.0 * k->p1 * x + 2.0 * k->p2 * y;
            double j22 = radial + 2.0 * yy * dradial + 6.0 * k->p1 * y + 2.0 * k->p2 * x;
            double det = j11 * j22 - j12 * j12;
            x = x - (j22 * ex - j12 * ey) / det;
            y = y - (j11 * ey - j12 * ex) / det;
        }
        out[2 * i] = x;
        out[2 * i + 1] = y;
    }
}

static int compare_doubles(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static void linspace(double start, double stop, int num, double *out)
{
    /* numpy.linspace: start + i * step, the last value exactly stop. */
    double step = (stop - start) / (num - 1);
    for (int i = 0; i < num; i++) out[i] = start + i * step;
    out[num - 1] = stop;
}

typedef enum { FOUND, REFUSED, TOO_WIDE, NO_MEMORY } Outcome;

typedef struct {
    const unsigned char *pix;
    int w, h;
    Py_ssize_t stride;   /* bytes from one row to the next */
} Image;

/* The refinement itself: plain C on memory the caller holds, so it runs without the
 * interpreter lock (the decoding thread's Python parts go on meanwhile). out: the refined
 * pixels (8) then the ideal normalised corners (8), written only when FOUND. */
static Outcome refine_corners(const Image *im, const double *c, const Lens *k, int samples, double search_px,
                              double quiet_sides, int paired, double min_contrast, double *out)
{
    Outcome outcome = FOUND;
    double *prof = NULL;
    double along[4][2], length[4], side_px = 0.0;
    for (int i = 0; i < 4; i++) {
        int j = (i + 1) % 4;
        along[i][0] = c[2 * j] - c[2 * i];
        along[i][1] = c[2 * j + 1] - c[2 * i + 1];
        length[i] = hypot(along[i][0], along[i][1]);
        side_px += length[i];
    }
    side_px /= 4.0;
    if (!(side_px >= 8.0)) {   /* also NaN corners */
        outcome = REFUSED;
        goto end;
    }
    /* Scan a little more than half a border cell inwards and outwards (cells are side/6 or
     * less); outwards the white quiet zone may be thin with a dark plate beyond: stay inside it
     * where the marker is most foreshortened, and reach as far inwards (refine._quiet_reach). */
    double reach = 0.4 * side_px / 6.0 + 1.0;
    if (search_px < reach) reach = search_px;
    double reach_in = reach, reach_out = reach;
    if (quiet_sides >= 0.0 && paired) {   /* a board's squares: refine.PAIRED_CLEARANCE_PX */
        double inside = quiet_sides * side_px - PAIRED_CLEARANCE_PX;
        if (inside < PAIRED_MIN_REACH_PX) inside = PAIRED_MIN_REACH_PX;
        if (inside < reach_out) reach_out = inside;
    } else if (quiet_sides >= 0.0) {
        double across = INFINITY;
        for (int i = 0; i < 4; i++) {
            double a = 0.5 * (length[(i + 3) % 4] + length[(i + 1) % 4]);
            if (a < across) across = a;
        }
        double inside = quiet_sides * across - PLATE_CLEARANCE_PX;
        if (inside < MIN_REACH_PX) inside = MIN_REACH_PX;
        if (inside < reach_in) reach_in = reach_out = inside;
    }
    int n_off = (int)ceil((reach_in + reach_out) * 6.0) + 1;
    if (n_off > MAX_OFFSETS || n_off < 7) {
        outcome = TOO_WIDE;
        goto end;
    }
    double offsets[MAX_OFFSETS], ts[MAX_SAMPLES];
    linspace(-reach_in, reach_out, n_off, offsets);
    linspace(0.12, 0.88, samples, ts);

    double centre_x = (c[0] + c[2] + c[4] + c[6]) / 4.0, centre_y = (c[1] + c[3] + c[5] + c[7]) / 4.0;
    double normal[4][2];
    for (int i = 0; i < 4; i++) {
        int j = (i + 1) % 4;
        normal[i][0] = along[i][1] / length[i];
        normal[i][1] = -along[i][0] / length[i];
        double mx = (c[2 * i] + c[2 * j]) / 2.0 - centre_x, my = (c[2 * i + 1] + c[2 * j + 1]) / 2.0 - centre_y;
        if (normal[i][0] * mx + normal[i][1] * my < 0) {
            normal[i][0] = -normal[i][0];
            normal[i][1] = -normal[i][1];
        }
    }
    /* Each sample's profile across its edge: its dark and bright levels, then its contrast. */
    prof = malloc(sizeof(double) * 4 * samples * n_off);
    if (prof == NULL) {
        outcome = NO_MEMORY;
        goto end;
    }
#define PROF(q, o) prof[(q) * n_off + (o)]
    double lo[4 * MAX_SAMPLES], contrast[4 * MAX_SAMPLES], sorted[4 * MAX_SAMPLES];
    double pts[4 * MAX_SAMPLES][2];
    for (int i = 0; i < 4; i++) {
        for (int s = 0; s < samples; s++) {
            int q = i * samples + s;
            double px = c[2 * i] + ts[s] * along[i][0], py = c[2 * i + 1] + ts[s] * along[i][1];
            pts[q][0] = px;
            pts[q][1] = py;
            for (int o = 0; o < n_off; o++)
                PROF(q, o) = bilinear(im->pix, im->stride, im->w, im->h, px + offsets[o] * normal[i][0],
                                      py + offsets[o] * normal[i][1]);
            lo[q] = (PROF(q, 0) + PROF(q, 1) + PROF(q, 2)) / 3.0;
            double hi = (PROF(q, n_off - 3) + PROF(q, n_off - 2) + PROF(q, n_off - 1)) / 3.0;
            contrast[q] = hi - lo[q];
            sorted[q] = contrast[q];
        }
    }
    int n = 4 * samples;
    qsort(sorted, (size_t)n, sizeof(double), compare_doubles);
    double median = n % 2 ? sorted[n / 2] : 0.5 * (sorted[n / 2 - 1] + sorted[n / 2]);
    double floor_ = 0.5 * median > NOISE_FLOOR_LEVELS ? 0.5 * median : NOISE_FLOOR_LEVELS;
    if (min_contrast < floor_) floor_ = min_contrast;

    int ok[4 * MAX_SAMPLES];
    for (int i = 0; i < 4; i++) {
        int count = 0;
        for (int s = 0; s < samples; s++) {
            int q = i * samples + s;
            ok[q] = contrast[q] >= floor_;
            count += ok[q];
        }
        if (count < samples / 2) {
            outcome = REFUSED;
            goto end;
        }
    }
    /* Area estimator: the edge sits where a sharp step of the same area would (trapezoid rule). */
    double edge[4 * MAX_SAMPLES * 2], ideal[4 * MAX_SAMPLES * 2];
    for (int i = 0; i < 4; i++) {
        for (int s = 0; s < samples; s++) {
            int q = i * samples + s;
            double scale = ok[q] ? contrast[q] : 1.0;
            double area = 0.0, prev = 1.0 - (PROF(q, 0) - lo[q]) / scale;
            for (int o = 1; o < n_off; o++) {
                double dark = 1.0 - (PROF(q, o) - lo[q]) / scale;
                area += (dark + prev) * (0.5 * (offsets[o] - offsets[o - 1]));
                prev = dark;
            }
            double at = offsets[0] + area;
            edge[2 * q] = pts[q][0] + at * normal[i][0];
            edge[2 * q + 1] = pts[q][1] + at * normal[i][1];
        }
    }
    undistort(k, n, edge, ideal);
    /* A line through each side's good samples: total least squares, as refine._fit_lines with
     * the bad samples replaced by the good ones' mean. */
    double centres[4][2], dirs[4][2];
    for (int i = 0; i < 4; i++) {
        double gx = 0.0, gy = 0.0;
        int count = 0;
        for (int s = 0; s < samples; s++) {
            int q = i * samples + s;
            if (ok[q]) {
                gx += ideal[2 * q];
                gy += ideal[2 * q + 1];
                count++;
            }
        }
        gx /= count;
        gy /= count;
        double sx = 0.0, sy = 0.0;
        for (int s = 0; s < samples; s++) {
            int q = i * samples + s;
            sx += ok[q] ? ideal[2 * q] : gx;
            sy += ok[q] ? ideal[2 * q + 1] : gy;
        }
        double mx = sx / samples, my = sy / samples, sxx = 0.0, syy = 0.0, sxy = 0.0;
        for (int s = 0; s < samples; s++) {
            int q = i * samples + s;
            double dx = (ok[q] ? ideal[2 * q] : gx) - mx, dy = (ok[q] ? ideal[2 * q + 1] : gy) - my;
            sxx += dx * dx;
            syy += dy * dy;
            sxy += dx * dy;
        }
        double angle = 0.5 * atan2(2.0 * sxy, sxx - syy);
        centres[i][0] = mx;
        centres[i][1] = my;
        dirs[i][0] = cos(angle);
        dirs[i][1] = sin(angle);
    }
    /* Corner i lies on sides i - 1 and i. */
    for (int i = 0; i < 4; i++) {
        int p = (i + 3) % 4;
        double denom = dirs[p][0] * dirs[i][1] - dirs[p][1] * dirs[i][0];
        if (fabs(denom) < 1e-9) {
            outcome = REFUSED;
            goto end;
        }
        double t = ((centres[i][0] - centres[p][0]) * dirs[i][1] - (centres[i][1] - centres[p][1]) * dirs[i][0])
                   / denom;
        double ix = centres[p][0] + t * dirs[p][0], iy = centres[p][1] + t * dirs[p][1];
        double xd, yd;
        distort(k, ix, iy, &xd, &yd);
        double u = xd * k->fx + k->cx, v = yd * k->fy + k->cy;
        if (hypot(u - c[2 * i], v - c[2 * i + 1]) > 0.25 * side_px) {   /* a wild fit */
            outcome = REFUSED;
            goto end;
        }
        out[2 * i] = u;
        out[2 * i + 1] = v;
        out[8 + 2 * i] = ix;
        out[8 + 2 * i + 1] = iy;
    }
end:
    free(prof);
    return outcome;
}

/* refine(gray, corners, lens, samples_per_side, search_px, quiet_zone_sides, paired, min_contrast, out)
 *   -> bool
 *   gray: 2-D uint8 image (rows may be padded); corners: 8 float64 (4 corners, x y);
 *   lens: 9 float64 (fx fy cx cy k1 k2 p1 p2 k3); quiet_zone_sides: the quiet zone's width over
 *   the marker's side, < 0: not known; paired: a board's square (refine.PAIRED_CLEARANCE_PX);
 *   out: 16 writable float64, the refined pixels then the ideal normalised corners.
 *   False when an edge cannot be located; out is then left as it was. */
static PyObject *refine(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *gray;
    Py_buffer img, cb, lb, ob;
    int samples;
    double search_px, quiet_sides, min_contrast;
    int paired;
    if (!PyArg_ParseTuple(args, "Oy*y*iddpdw*", &gray, &cb, &lb, &samples, &search_px, &quiet_sides,
                          &paired, &min_contrast, &ob))
        return NULL;
    PyObject *result = NULL;
    int have_img = 0;
    if (cb.len != 8 * (Py_ssize_t)sizeof(double) || lb.len != 9 * (Py_ssize_t)sizeof(double)
        || ob.len != 16 * (Py_ssize_t)sizeof(double)) {
        PyErr_SetString(PyExc_ValueError, "corners: 8 float64, lens: 9 float64, out: 16 float64");
        goto done;
    }
    if (samples < 2 || samples > MAX_SAMPLES) {
        PyErr_Format(PyExc_ValueError, "samples_per_side %d: 2 to %d", samples, MAX_SAMPLES);
        goto done;
    }
    if (PyObject_GetBuffer(gray, &img, PyBUF_STRIDED_RO) < 0) goto done;
    have_img = 1;
    if (img.ndim != 2 || img.itemsize != 1 || img.strides[1] != 1 || img.shape[0] < 2 || img.shape[1] < 2) {
        PyErr_SetString(PyExc_ValueError, "gray: a 2-D uint8 image with contiguous rows");
        goto done;
    }
    Image im = {(const unsigned char *)img.buf, (int)img.shape[1], (int)img.shape[0], img.strides[0]};
    const double *lv = (const double *)lb.buf;
    Lens k = {lv[0], lv[1], lv[2], lv[3], lv[4], lv[5], lv[6], lv[7], lv[8]};
    Outcome outcome;
    Py_BEGIN_ALLOW_THREADS
    outcome = refine_corners(&im, (const double *)cb.buf, &k, samples, search_px, quiet_sides, paired,
                             min_contrast,
                             (double *)ob.buf);
    Py_END_ALLOW_THREADS
    switch (outcome) {
    case FOUND: result = Py_NewRef(Py_True); break;
    case REFUSED: result = Py_NewRef(Py_False); break;
    case TOO_WIDE: PyErr_Format(PyExc_ValueError, "search %g px: outside the kernel's range", search_px); break;
    case NO_MEMORY: PyErr_NoMemory(); break;
    }
done:
    if (have_img) PyBuffer_Release(&img);
    PyBuffer_Release(&cb);
    PyBuffer_Release(&lb);
    PyBuffer_Release(&ob);
    return result;
}

static PyMethodDef methods[] = {
    {"refine", refine, METH_VARARGS,
     "refine(gray, corners, lens, samples_per_side, search_px, quiet_zone_sides, paired, min_contrast, out) -> bool"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_edges", NULL, -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__edges(void) { return PyModule_Create(&module); }
