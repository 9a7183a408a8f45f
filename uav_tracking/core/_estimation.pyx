# cython: language_level=3, boundscheck=False, wraparound=False, initializedcheck=False
# cython: cdivision=True, infer_types=False
"""The estimator's small-matrix arithmetic, compiled, with numpy's numbers to the bit.

numpy's ``@`` and ``linalg`` on these 2x2 to 6x6 float64 matrices call the OpenBLAS that numpy
bundles (``scipy_openblas64_``): ``cblas_dgemm`` for a product of matrices, ``cblas_dgemv`` for a
matrix and a vector, LAPACK's ``dgesv`` for ``solve`` and ``inv`` and ``dpotrf`` for
``cholesky``. Its kernels fuse multiply-adds and pick their code per processor, so no loop written
here could reproduce them; calling the same functions with the arguments numpy passes (row-major,
a transposed view as a transpose flag, numpy's matmul.c.src and umath_linalg.cpp) gives the same
bits on every processor, because it runs the same code. Elementwise sums and halvings are plain
IEEE operations (setup.py compiles without fast-math and without FMA contraction).

:mod:`uav_tracking.core.compiled` finds the library numpy loaded, hands its function addresses to
:func:`bind` and checks a few products against numpy before anything uses them; without it the
numpy code of :mod:`.estimation` and :mod:`.fusion` runs (the reference, which the tests compare
to this bit for bit). A matrix larger than ``MAX_DIM`` or not C-contiguous float64 makes these
functions raise (TypeError, ValueError or BufferError), and the callers fall back to numpy; the
batch functions over lists of estimates (:func:`estimate_checks`, :func:`fuse_if_all_agree`)
answer None for what they do not take instead.
"""
from cpython.mem cimport PyMem_Free, PyMem_Malloc
from libc.math cimport atan2, cos, fabs, isfinite, isinf, sin, sqrt
import math

import numpy as np

ctypedef long long blasint

ctypedef void (*dgemm_f)(int, int, int, blasint, blasint, blasint, double, const double *, blasint,
                         const double *, blasint, double, double *, blasint) noexcept nogil
ctypedef void (*dgemv_f)(int, int, blasint, blasint, double, const double *, blasint,
                         const double *, blasint, double, double *, blasint) noexcept nogil
ctypedef void (*dgesv_f)(blasint *, blasint *, double *, blasint *, blasint *, double *, blasint *,
                         blasint *) noexcept nogil
ctypedef void (*dpotrf_f)(char *, blasint *, double *, blasint *, blasint *) noexcept nogil

# CBLAS enumerations
cdef enum:
    ROW_MAJOR = 101
    COL_MAJOR = 102
    NO_TRANS = 111
    TRANS = 112

cdef enum:
    MAX_DIM = 8                      # largest state (Singer: 6); the work buffers are on the stack

cdef dgemm_f _dgemm = NULL
cdef dgemv_f _dgemv = NULL
cdef dgesv_f _dgesv = NULL
cdef dpotrf_f _dpotrf = NULL

_empty = np.empty
_zeros = np.zeros
_python_hypot = math.hypot            # CPython's own algorithm, not libm's hypot: radar.measure uses it
_LinAlgError = np.linalg.LinAlgError

MAX_STATE = MAX_DIM


def bind(size_t dgemm, size_t dgemv, size_t dgesv, size_t dpotrf):
    """Take the addresses of numpy's ``cblas_dgemm``, ``cblas_dgemv``, ``dgesv`` and ``dpotrf``
    (ILP64: 64-bit integers); 0 unbinds."""
    global _dgemm, _dgemv, _dgesv, _dpotrf
    _dgemm = <dgemm_f> dgemm
    _dgemv = <dgemv_f> dgemv
    _dgesv = <dgesv_f> dgesv
    _dpotrf = <dpotrf_f> dpotrf


def bound():
    return _dgemm != NULL and _dgemv != NULL and _dgesv != NULL and _dpotrf != NULL


cdef inline int _check(Py_ssize_t n) except -1:
    if _dgemm == NULL:
        raise TypeError("numpy's BLAS is not bound")
    if n < 2 or n > MAX_DIM:
        raise ValueError("state size out of range")
    return 0


# -- numpy's calls --------------------------------------------------------------------------------
cdef inline void _mm(const double *a, bint a_transposed, const double *b, bint b_transposed,
                     double *c, blasint m, blasint k, blasint n) noexcept nogil:
    """c (m x n, C order) = op(a) op(b), m, k, n all > 1, as numpy's matmul calls cblas_dgemm:
    a C-contiguous operand is NoTrans with its row length as leading dimension; the transposed
    view of a C-contiguous array is Trans with the row length of that array."""
    _dgemm(ROW_MAJOR, TRANS if a_transposed else NO_TRANS, TRANS if b_transposed else NO_TRANS,
           m, n, k, 1.0, a, m if a_transposed else k, b, k if b_transposed else n, 0.0, c, n)


cdef inline void _mv(const double *a, bint a_transposed, const double *x, double *y,
                     blasint m, blasint n) noexcept nogil:
    """y (m) = op(a) x, op(a) m x n, as numpy's matmul calls cblas_dgemv for a matrix and a
    vector: a C-contiguous matrix column-major and transposed, a transposed view row-major and
    transposed."""
    if a_transposed:
        _dgemv(ROW_MAJOR, TRANS, n, m, 1.0, a, m, x, 1, 0.0, y, 1)
    else:
        _dgemv(COL_MAJOR, TRANS, n, m, 1.0, a, n, x, 1, 0.0, y, 1)


cdef inline int _solve_columns(const double *a, double *columns, blasint n, blasint nrhs) except -1 nogil:
    """numpy.linalg.solve(a, b) for a C-ordered n x n ``a``, the right-hand sides ``columns``
    given and returned in Fortran order (column j of b at columns[j * n]), as numpy's
    umath_linalg hands them to dgesv; a singular ``a`` raises LinAlgError("Singular matrix")."""
    cdef double fortran[MAX_DIM * MAX_DIM]
    cdef blasint pivots[MAX_DIM]
    cdef blasint info = 0, lda = n, ldb = n, order = n, count = nrhs
    cdef Py_ssize_t i, j
    for j in range(n):
        for i in range(n):
            fortran[j * n + i] = a[i * n + j]
    _dgesv(&order, &count, fortran, &lda, pivots, columns, &ldb, &info)
    if info != 0:
        with gil:
            raise _LinAlgError("Singular matrix")
    return 0


cdef inline int _inverse(const double *a, double *out, blasint n) except -1 nogil:
    """numpy.linalg.inv(a) into ``out`` (C order): dgesv against the identity."""
    cdef double columns[MAX_DIM * MAX_DIM]
    cdef Py_ssize_t i, j
    for j in range(n * n):
        columns[j] = 0.0
    for j in range(n):
        columns[j * n + j] = 1.0
    _solve_columns(a, columns, n, n)
    for i in range(n):
        for j in range(n):
            out[i * n + j] = columns[j * n + i]
    return 0


cdef inline void _symmetrised(const double *c, double *out, Py_ssize_t n) noexcept nogil:
    """0.5 * (c + c.T)."""
    cdef Py_ssize_t i, j
    for i in range(n):
        for j in range(n):
            out[i * n + j] = 0.5 * (c[i * n + j] + c[j * n + i])


# -- the estimator's steps --------------------------------------------------------------------------
def predict(const double[::1] mean, const double[:, ::1] covariance, const double[:, ::1] transition,
            const double[:, ::1] process_noise):
    """(F x, sym(F P F^T + Q)): :func:`~uav_tracking.core.estimation.predicted`'s numbers."""
    cdef Py_ssize_t n = mean.shape[0]
    _check(n)
    if covariance.shape[0] != n or covariance.shape[1] != n or transition.shape[0] != n \
            or transition.shape[1] != n or process_noise.shape[0] != n or process_noise.shape[1] != n:
        raise ValueError("shapes")
    out_mean = _empty(n)
    out_cov = _empty((n, n))
    cdef double[::1] m = out_mean
    cdef double[:, ::1] c = out_cov
    _predict_into(&mean[0], &covariance[0, 0], &transition[0, 0], &process_noise[0, 0], &m[0], &c[0, 0], n)
    return out_mean, out_cov


cdef inline void _predict_into(const double *mean, const double *covariance, const double *transition,
                               const double *process_noise, double *m, double *c, Py_ssize_t n) noexcept nogil:
    """m = F x, c = sym(F P F^T + Q)."""
    cdef double fp[MAX_DIM * MAX_DIM]
    cdef double fpf[MAX_DIM * MAX_DIM]
    cdef Py_ssize_t i
    _mm(transition, False, covariance, False, fp, n, n, n)
    _mm(fp, False, transition, True, fpf, n, n, n)
    for i in range(n * n):
        fpf[i] = fpf[i] + process_noise[i]
    _symmetrised(fpf, c, n)
    _mv(transition, False, mean, m, n, n)


cdef int _innovation_terms(const double *covariance, const double *jacobian, const double *noise,
                           double *hp, double *s, Py_ssize_t n) except -1 nogil:
    """H P (2 x n) and S = H P H^T + R (2 x 2)."""
    cdef double hph[4]
    cdef Py_ssize_t i
    _mm(jacobian, False, covariance, False, hp, 2, n, n)
    _mm(hp, False, jacobian, True, hph, 2, n, 2)
    for i in range(4):
        s[i] = hph[i] + noise[i]
    return 0


def kalman_update(const double[::1] mean, const double[:, ::1] covariance, const double[::1] innovation,
                  const double[:, ::1] jacobian, const double[:, ::1] noise_covariance):
    """:func:`~uav_tracking.core.estimation.kalman_update`'s numbers (Joseph form, symmetrised)."""
    cdef Py_ssize_t n = mean.shape[0]
    _check(n)
    if covariance.shape[0] != n or covariance.shape[1] != n or jacobian.shape[0] != 2 \
            or jacobian.shape[1] != n or innovation.shape[0] != 2 or noise_covariance.shape[0] != 2 \
            or noise_covariance.shape[1] != 2:
        raise ValueError("shapes")
    out_mean = _empty(n)
    out_cov = _empty((n, n))
    cdef double[::1] m = out_mean
    cdef double[:, ::1] c = out_cov
    _kalman_update_into(&mean[0], &covariance[0, 0], &innovation[0], &jacobian[0, 0], &noise_covariance[0, 0],
                        &m[0], &c[0, 0], n)
    return out_mean, out_cov


cdef int _kalman_update_into(const double *mean, const double *covariance, const double *innovation,
                             const double *jacobian, const double *noise_covariance, double *m, double *c,
                             Py_ssize_t n) except -1 nogil:
    """m = x + K nu, c = sym((I - K H) P (I - K H)^T + K R K^T), K = P H^T S^-1."""
    cdef Py_ssize_t i
    cdef double hp[2 * MAX_DIM]
    cdef double s[4]
    cdef double gain_t[2 * MAX_DIM]       # solve(S, H P): 2 x n, C order; gain = its transpose
    cdef double gh[MAX_DIM * MAX_DIM]
    cdef double a[MAX_DIM * MAX_DIM]
    cdef double b[MAX_DIM * MAX_DIM]
    cdef double gr[2 * MAX_DIM]
    cdef double step[MAX_DIM]
    _innovation_terms(covariance, jacobian, noise_covariance, hp, s, n)
    # solve(S, H P): the right-hand sides in Fortran order are the columns of H P, and the
    # solution's Fortran order is gain = solve(...).T in C order (n x 2).
    cdef double gain[2 * MAX_DIM]
    for i in range(n):
        gain[2 * i] = hp[i]
        gain[2 * i + 1] = hp[n + i]
    _solve_columns(s, gain, 2, n)
    for i in range(n):                    # the C-ordered solution numpy holds (2 x n)
        gain_t[i] = gain[2 * i]
        gain_t[n + i] = gain[2 * i + 1]
    # numpy's gain is a transposed view of gain_t: a Trans operand with gain_t's row length.
    _mm(gain_t, True, jacobian, False, gh, n, 2, n)
    for i in range(n * n):
        gh[i] = (1.0 if i % (n + 1) == 0 else 0.0) - gh[i]          # I - K H
    _mm(gh, False, covariance, False, a, n, n, n)
    _mm(a, False, gh, True, b, n, n, n)                             # (I - K H) P (I - K H)^T
    _mm(gain_t, True, noise_covariance, False, gr, n, 2, 2)         # K R
    _mm(gr, False, gain_t, False, a, n, 2, n)                       # K R K^T (K^T = gain_t, C order)
    for i in range(n * n):
        b[i] = b[i] + a[i]
    _symmetrised(b, c, n)
    _mv(gain_t, True, innovation, step, n, 2)
    for i in range(n):
        m[i] = mean[i] + step[i]
    return 0


cdef const double **_pointer_pairs(Py_ssize_t k) except NULL:
    """Room for 2 k pointers (k estimates' means, then their covariances); PyMem_Free it."""
    cdef const double **out = <const double **> PyMem_Malloc(2 * k * sizeof(double *))
    if out == NULL:
        raise MemoryError()
    return out


def fuse(const double[:, ::1] means, const double[:, :, ::1] covariances):
    """(x_F, P_F) of :func:`~uav_tracking.core.estimation.fuse` for k >= 2 estimates (eqs. 5-6)."""
    cdef Py_ssize_t k = means.shape[0], n = means.shape[1], e
    _check(n)
    if k < 2 or covariances.shape[0] != k or covariances.shape[1] != n or covariances.shape[2] != n:
        raise ValueError("shapes")
    cdef const double **mean_of = _pointer_pairs(k)
    cdef const double **cov_of = mean_of + k
    try:
        for e in range(k):
            mean_of[e] = &means[e, 0]
            cov_of[e] = &covariances[e, 0, 0]
        return _fused(mean_of, cov_of, k, n)
    finally:
        PyMem_Free(mean_of)


cdef object _fused(const double **mean_of, const double **cov_of, Py_ssize_t k, Py_ssize_t n):
    """(x_F, P_F) of eqs. (5)-(6) from k estimates' arrays: P_F = sym((sum P_j^-1)^-1),
    x_F = P_F sum P_j^-1 x_j, summed in their order; LinAlgError for a singular matrix."""
    cdef Py_ssize_t e, i
    cdef double information[MAX_DIM * MAX_DIM]
    cdef double vector[MAX_DIM]
    cdef double inverse[MAX_DIM * MAX_DIM]
    cdef double product[MAX_DIM]
    cdef double cov[MAX_DIM * MAX_DIM]
    for i in range(n * n):
        information[i] = 0.0
    for i in range(n):
        vector[i] = 0.0
    for e in range(k):
        _inverse(cov_of[e], inverse, n)
        for i in range(n * n):
            information[i] = information[i] + inverse[i]
        _mv(inverse, False, mean_of[e], product, n, n)
        for i in range(n):
            vector[i] = vector[i] + product[i]
    _inverse(information, cov, n)
    out_mean = _empty(n)
    out_cov = _empty((n, n))
    cdef double[::1] m = out_mean
    cdef double[:, ::1] c = out_cov
    _symmetrised(cov, &c[0, 0], n)
    _mv(&c[0, 0], False, vector, &m[0], n, n)
    return out_mean, out_cov


def position_agreement(const double[:, ::1] means, const double[:, :, ::1] covariances, Py_ssize_t x_index,
                       Py_ssize_t y_index, double gamma):
    """The (k, k) agreement of :func:`~uav_tracking.core.fusion.consistent_estimates` for k
    estimates of one stamp: d^T (P_a + P_b)^-1 d <= gamma for each pair, d the difference of the
    positions (``x_index``, ``y_index`` of the state) and P their 2x2 position covariances; True
    on the diagonal."""
    cdef Py_ssize_t k = means.shape[0], n = means.shape[1], a, b
    _check(n)
    if covariances.shape[0] != k or covariances.shape[1] != n or covariances.shape[2] != n \
            or not (0 <= x_index < n and 0 <= y_index < n):
        raise ValueError("shapes")
    out = np.zeros((k, k), dtype=bool)          # np.eye's, without its Python-level set-up
    cdef unsigned char[:, ::1] agree = out.view(np.uint8)
    for a in range(k):
        agree[a, a] = 1
    cdef double s[4]
    cdef double d[2]
    cdef Py_ssize_t ix[2]
    cdef double distance
    ix[0] = x_index
    ix[1] = y_index
    for a in range(k):
        for b in range(a + 1, k):
            d[0] = means[a, x_index] - means[b, x_index]
            d[1] = means[a, y_index] - means[b, y_index]
            s[0] = covariances[a, ix[0], ix[0]] + covariances[b, ix[0], ix[0]]
            s[1] = covariances[a, ix[0], ix[1]] + covariances[b, ix[0], ix[1]]
            s[2] = covariances[a, ix[1], ix[0]] + covariances[b, ix[1], ix[0]]
            s[3] = covariances[a, ix[1], ix[1]] + covariances[b, ix[1], ix[1]]
            _pair_solve(s, d, &distance)
            agree[a, b] = agree[b, a] = distance <= gamma
    return out


def fuse_if_all_agree(list estimates, Py_ssize_t x_index, Py_ssize_t y_index, double gamma):
    """The common case of a fusion step in one call: for k >= 2 confirmed estimates of one stamp
    that all agree (:func:`position_agreement` of every pair, with its numbers and its
    LinAlgError), the (x_F, P_F) of :func:`fuse`, read from each estimate's own arrays (the same
    numbers as from their stack); False if they agree but a covariance or the fused information is
    singular (where :func:`fuse` raises LinAlgError). None otherwise (fewer than two, a tentative one,
    stamps that differ, a pair that disagrees, arrays not C-ordered float64 of one size in
    range): then the caller takes the general way, consistent_estimates and fuse."""
    cdef Py_ssize_t k = len(estimates), n = 0, e
    if k < 2 or _dgemm == NULL:
        return None
    stamp = estimates[0].stamp
    cdef list held = []                       # the buffers, alive while their pointers are used
    cdef const double[::1] m
    cdef const double[:, ::1] c
    cdef const double **mean_of = _pointer_pairs(k)
    cdef const double **cov_of = mean_of + k
    try:
        for e in range(k):
            estimate = estimates[e]
            if estimate.tentative or not (estimate.stamp == stamp):
                return None
            mean, cov = estimate.mean, estimate.covariance
            if type(mean) is not _ndarray or type(cov) is not _ndarray or mean.dtype != _float64 \
                    or cov.dtype != _float64 or mean.ndim != 1 or cov.ndim != 2:
                return None
            try:
                m = mean
                c = cov
            except (ValueError, BufferError):
                return None
            if e == 0:
                n = m.shape[0]
                if not 2 <= n <= MAX_DIM or not (0 <= x_index < n and 0 <= y_index < n):
                    return None
            if m.shape[0] != n or c.shape[0] != n or c.shape[1] != n:
                return None
            held.append((m, c))
            mean_of[e] = &m[0]
            cov_of[e] = &c[0, 0]
        return _fuse_if_all_agree(mean_of, cov_of, k, n, x_index, y_index, gamma)
    finally:
        PyMem_Free(mean_of)


cdef object _fuse_if_all_agree(const double **mean_of, const double **cov_of, Py_ssize_t k, Py_ssize_t n,
                               Py_ssize_t x, Py_ssize_t y, double gamma):
    cdef Py_ssize_t a, b
    cdef double s[4]
    cdef double d[2]
    cdef double distance
    for a in range(k):                      # position_agreement's pairs, in its order
        for b in range(a + 1, k):
            d[0] = mean_of[a][x] - mean_of[b][x]
            d[1] = mean_of[a][y] - mean_of[b][y]
            s[0] = cov_of[a][x * n + x] + cov_of[b][x * n + x]
            s[1] = cov_of[a][x * n + y] + cov_of[b][x * n + y]
            s[2] = cov_of[a][y * n + x] + cov_of[b][y * n + x]
            s[3] = cov_of[a][y * n + y] + cov_of[b][y * n + y]
            _pair_solve(s, d, &distance)
            if not distance <= gamma:
                return None
    try:
        return _fused(mean_of, cov_of, k, n)       # fuse's sums, in its order
    except _LinAlgError:
        return False


cdef inline int _pair_solve(const double *s, const double *d, double *distance) except -1 nogil:
    """d^T solve(S, d) as numpy's batched solve and einsum("ij,ij->i") compute it."""
    cdef double column[2]
    column[0] = d[0]
    column[1] = d[1]
    _solve_columns(s, column, 2, 1)
    distance[0] = (0.0 + d[0] * column[0]) + d[1] * column[1]
    return 0


cdef class VarianceFloor:
    """The smallest variance of each state, held in C (an argument of :func:`is_valid_arrays`
    taken without a buffer's set-up at each call)."""
    cdef double values[MAX_DIM]
    cdef Py_ssize_t size

    def __init__(self, const double[::1] values):
        if not 0 < values.shape[0] <= MAX_DIM:
            raise ValueError("state size out of range")
        self.size = values.shape[0]
        for i in range(self.size):
            self.values[i] = values[i]


def is_valid_arrays(const double[::1] mean, const double[:, ::1] covariance, VarianceFloor floor=None):
    """:func:`~uav_tracking.core.estimation.is_valid_estimate` of a float64 mean and covariance
    of matching sizes: both finite, the variances at least ``floor`` (if given), the covariance
    symmetric within that function's tolerance and positive definite by numpy's Cholesky (dpotrf
    of the lower triangle, in Fortran order)."""
    cdef Py_ssize_t n = covariance.shape[0]
    _check(n)
    if covariance.shape[1] != n or mean.shape[0] != n or (floor is not None and floor.size != n):
        raise ValueError("shapes")
    return _valid_arrays(&mean[0], &covariance[0, 0], n, floor)


cdef bint _valid_arrays(const double *mean, const double *p, Py_ssize_t n, VarianceFloor floor) noexcept:
    cdef Py_ssize_t i, j
    cdef double largest = 0.0, tolerance
    for i in range(n):
        if not isfinite(mean[i]):
            return False
    for i in range(n * n):
        if not isfinite(p[i]):
            return False
        if fabs(p[i]) > largest:
            largest = fabs(p[i])
    if floor is not None:
        for i in range(n):
            if not p[i * n + i] >= floor.values[i]:
                return False
    tolerance = 1e-9 * (largest if largest > 1.0 else 1.0)
    for i in range(n):
        for j in range(n):
            if not (fabs(p[i * n + j] - p[j * n + i]) <= tolerance + 1e-9 * fabs(p[j * n + i])):
                return False
    cdef double fortran[MAX_DIM * MAX_DIM]
    cdef blasint order = n, lda = n, info = 0
    cdef char lower = b'L'
    for j in range(n):
        for i in range(n):
            fortran[j * n + i] = p[i * n + j]
    _dpotrf(&lower, &order, fortran, &lda, &info)
    return info == 0


_ndarray = np.ndarray
_float64 = np.dtype(np.float64)


def estimate_checks(list estimates, Py_ssize_t dim, VarianceFloor floor=None, Py_ssize_t axis=0,
                    double max_position=math.inf, double max_speed=math.inf):
    """For each estimate (``stamp``, ``mean``, ``covariance``): 1 unless is_valid_estimate(estimate,
    dim, floor) (:func:`is_valid_arrays`, a finite stamp); else, with ``axis`` > 0 (the model's
    axis size), 2 if its position (entries 0, axis) is beyond ``max_position`` in x or y or its
    speed (entries 1, axis + 1, by Python's hypot) above ``max_speed``, as
    :func:`~uav_tracking.core.wire.beyond_any_vehicle` says; else 0. None for an estimate this
    does not test (arrays not C-ordered float64, a stamp not a float, a size out of range): the
    caller tests it in Python."""
    cdef list out = []
    cdef const double[::1] m
    cdef const double[:, ::1] c
    cdef int code
    if axis > 0 and axis + 1 >= dim:
        raise ValueError("axis")
    if _dgemm == NULL:
        return [None] * len(estimates)
    for estimate in estimates:
        # (getattr: an object without a stamp is is_valid_estimate's to judge, which may not read it)
        mean, cov, stamp = estimate.mean, estimate.covariance, getattr(estimate, "stamp", None)
        if type(mean) is not _ndarray or type(cov) is not _ndarray or not isinstance(stamp, float) \
                or mean.dtype != _float64 or cov.dtype != _float64 or not 2 <= dim <= MAX_DIM \
                or (floor is not None and floor.size != dim):
            out.append(None)
            continue
        if mean.ndim != 1 or cov.ndim != 2 or mean.shape[0] != dim or cov.shape[0] != dim or cov.shape[1] != dim:
            out.append(1)                               # is_valid_estimate's shape test
            continue
        try:
            m = mean
            c = cov
        except (ValueError, BufferError):               # not C-contiguous
            out.append(None)
            continue
        code = 0 if _valid_arrays(&m[0], &c[0, 0], dim, floor) and isfinite(stamp) else 1
        if code == 0 and axis > 0 and (fabs(m[0]) > max_position or fabs(m[axis]) > max_position
                                       or _python_hypot(m[1], m[axis + 1]) > max_speed):
            code = 2
        out.append(code)
    return out


def extrapolate(const double[::1] state, const double[:, ::1] transition, Py_ssize_t x_index,
                Py_ssize_t y_index, Py_ssize_t steps):
    """(steps + 1, 2) positions of x, F x, F F x, ...: LinearMotionModel.extrapolate_positions."""
    cdef Py_ssize_t n = state.shape[0], row, i
    _check(n)
    if transition.shape[0] != n or transition.shape[1] != n or steps < 0 \
            or not (0 <= x_index < n and 0 <= y_index < n):
        raise ValueError("shapes")
    cdef double current[MAX_DIM]
    cdef double following[MAX_DIM]
    out = _empty((steps + 1, 2))
    cdef double[:, ::1] o = out
    for i in range(n):
        current[i] = state[i]
    o[0, 0] = current[x_index]
    o[0, 1] = current[y_index]
    for row in range(1, steps + 1):
        _mv(&transition[0, 0], False, current, following, n, n)
        for i in range(n):
            current[i] = following[i]
        o[row, 0] = current[x_index]
        o[row, 1] = current[y_index]
    return out


def innovation_covariance(const double[:, ::1] covariance, const double[:, ::1] jacobian,
                          const double[:, ::1] noise_covariance):
    """S = H P H^T + R (2 x 2), as numpy computes it."""
    cdef Py_ssize_t n = covariance.shape[0]
    _check(n)
    if covariance.shape[1] != n or jacobian.shape[0] != 2 or jacobian.shape[1] != n \
            or noise_covariance.shape[0] != 2 or noise_covariance.shape[1] != 2:
        raise ValueError("shapes")
    cdef double hp[2 * MAX_DIM]
    out = _empty((2, 2))
    cdef double[:, ::1] s = out
    _innovation_terms(&covariance[0, 0], &jacobian[0, 0], &noise_covariance[0, 0], hp, &s[0, 0], n)
    return out


def mahalanobis_squared(const double[:, ::1] innovations, const double[:, ::1] innovation_covariance):
    """nu_i^T S^-1 nu_i of each row, as :func:`~uav_tracking.core.tracking.mahalanobis_squared`
    computes it (solve(S, innovations.T), then einsum("ij,ji->i"))."""
    cdef Py_ssize_t m = innovations.shape[0], i
    if _dgemm == NULL:
        raise TypeError("numpy's BLAS is not bound")
    if m < 1 or innovations.shape[1] != 2 or innovation_covariance.shape[0] != 2 \
            or innovation_covariance.shape[1] != 2:
        raise ValueError("shapes")
    columns = _empty(2 * m)
    cdef double[::1] x = columns
    out = _empty(m)
    cdef double[::1] d = out
    _mahalanobis_into(&innovations[0, 0], m, &innovation_covariance[0, 0], &x[0], &d[0])
    return out


cdef inline int _mahalanobis_into(const double *innovations, Py_ssize_t m, const double *s, double *x,
                                  double *d) except -1 nogil:
    """d[i] = nu_i^T S^-1 nu_i of the m C-ordered rows ``innovations``; ``x``: 2 m of work."""
    cdef Py_ssize_t i
    # The columns of innovations.T in Fortran order are the rows of innovations, in C order.
    for i in range(2 * m):
        x[i] = innovations[i]
    _solve_columns(s, x, 2, m)
    for i in range(m):
        d[i] = (0.0 + innovations[2 * i] * x[2 * i]) + innovations[2 * i + 1] * x[2 * i + 1]
    return 0


cdef inline void _measurement_terms(const double *mean, Py_ssize_t x_index, Py_ssize_t y_index,
                                    const double *uav_position, double *jacobian, Py_ssize_t n,
                                    double *expected) except *:
    """H (2 x n, zero but the position columns: radar.measurement_jacobian, eq. 25) and the
    noise-free [rho, beta] of radar.measure at the estimate's position."""
    cdef double dx = mean[x_index] - uav_position[0]
    cdef double dy = mean[y_index] - uav_position[1]
    cdef double rho2 = dx * dx + dy * dy
    cdef double rho = sqrt(rho2)
    cdef Py_ssize_t i
    for i in range(2 * n):
        jacobian[i] = 0.0
    jacobian[x_index] = dx / rho
    jacobian[y_index] = dy / rho
    jacobian[n + x_index] = -dy / rho2
    jacobian[n + y_index] = dx / rho2
    expected[0] = _python_hypot(dx, dy)
    expected[1] = atan2(dy, dx)


def ekf_update(const double[::1] mean, const double[:, ::1] covariance, Py_ssize_t x_index, Py_ssize_t y_index,
               const double[::1] uav_position, const double[::1] measurement,
               const double[:, ::1] noise_covariance):
    """(x+, P+) of :meth:`~uav_tracking.core.estimation.TargetEkf.update`: H and h(x) at the
    estimate's position, the bearing innovation wrapped with libm's atan2, sin and cos (those
    of Python's math module), then :func:`kalman_update`."""
    cdef Py_ssize_t n = mean.shape[0]
    _check(n)
    if covariance.shape[0] != n or covariance.shape[1] != n or uav_position.shape[0] != 2 \
            or measurement.shape[0] != 2 or not (0 <= x_index < n and 0 <= y_index < n):
        raise ValueError("shapes")
    jacobian = _empty((2, n))
    cdef double[:, ::1] h = jacobian
    cdef double expected[2]
    _measurement_terms(&mean[0], x_index, y_index, &uav_position[0], &h[0, 0], n, expected)
    innovation = _empty(2)
    cdef double[::1] nu = innovation
    nu[0] = measurement[0] - expected[0]
    nu[1] = measurement[1] - expected[1]
    if isinf(nu[1]):
        raise ValueError("math domain error")      # math.sin(inf), as the Python code raises
    nu[1] = atan2(sin(nu[1]), cos(nu[1]))
    return kalman_update(mean, covariance, innovation, jacobian, noise_covariance)


def gate(const double[::1] mean, const double[:, ::1] covariance, Py_ssize_t x_index, Py_ssize_t y_index,
         const double[::1] uav_position, const double[:, ::1] detections, const double[:, ::1] noise_covariance):
    """(H, S, innovations, d^2) of :meth:`~uav_tracking.core.tracking.Tracker._gate` for the
    (m, 2) detections (m >= 0), the bearing innovations wrapped as tracking.wrapped_innovations
    does with numpy's arctan2, sin and cos; only where those are libm's (compiled.py checks)."""
    cdef Py_ssize_t n = mean.shape[0], m = detections.shape[0], i
    _check(n)
    if covariance.shape[0] != n or covariance.shape[1] != n or uav_position.shape[0] != 2 \
            or (m and detections.shape[1] != 2) or not (0 <= x_index < n and 0 <= y_index < n):
        raise ValueError("shapes")
    jacobian = _empty((2, n))
    s = _empty((2, 2))
    cdef double[:, ::1] h = jacobian
    cdef double[:, ::1] sv = s
    cdef double expected[2]
    cdef double hp[2 * MAX_DIM]
    _measurement_terms(&mean[0], x_index, y_index, &uav_position[0], &h[0, 0], n, expected)
    _innovation_terms(&covariance[0, 0], &h[0, 0], &noise_covariance[0, 0], hp, &sv[0, 0], n)
    if m == 0:
        return jacobian, s, None, None
    innovations = _empty((m, 2))
    cdef double[:, ::1] nu = innovations
    for i in range(m):
        nu[i, 0] = detections[i, 0] - expected[0]
        nu[i, 1] = atan2(sin(detections[i, 1] - expected[1]), cos(detections[i, 1] - expected[1]))
    return jacobian, s, innovations, mahalanobis_squared(innovations, s)


def nearest_update(const double[::1] mean, const double[:, ::1] covariance, const double[:, ::1] transition,
                   const double[:, ::1] process_noise, Py_ssize_t x_index, Py_ssize_t y_index,
                   const double[::1] uav_position, const double[:, ::1] detections,
                   const double[:, ::1] noise_covariance, double gamma):
    """One scan of a confirmed track with nearest-neighbour association, in one call where
    :meth:`~uav_tracking.core.tracking.Tracker._update_confirmed` makes three, with their numbers:
    :func:`predict` (unless ``transition`` is None), :func:`gate` of the (m, 2) detections, then
    :func:`ekf_update` on the gated detection (d^2 <= ``gamma``) of least d^2, the first of equals.

    Returns (mean, covariance, the d^2 of every detection or None when m = 0, the index of the
    detection updated on or -1): the prediction's mean and covariance when none is gated.
    """
    cdef Py_ssize_t n = mean.shape[0], m = detections.shape[0], i, best = -1
    cdef bint predicting = transition is not None
    _check(n)
    if covariance.shape[0] != n or covariance.shape[1] != n or uav_position.shape[0] != 2 \
            or (m and detections.shape[1] != 2) or not (0 <= x_index < n and 0 <= y_index < n) \
            or noise_covariance.shape[0] != 2 or noise_covariance.shape[1] != 2:
        raise ValueError("shapes")
    if predicting and (process_noise is None or transition.shape[0] != n or transition.shape[1] != n
                       or process_noise.shape[0] != n or process_noise.shape[1] != n):
        raise ValueError("shapes")
    cdef double pm[MAX_DIM]
    cdef double pc[MAX_DIM * MAX_DIM]
    cdef double h[2 * MAX_DIM]
    cdef double hp[2 * MAX_DIM]
    cdef double s[4]
    cdef double expected[2]
    if predicting:
        _predict_into(&mean[0], &covariance[0, 0], &transition[0, 0], &process_noise[0, 0], pm, pc, n)
    else:
        for i in range(n):
            pm[i] = mean[i]
        for i in range(n * n):
            pc[i] = (&covariance[0, 0])[i]
    _measurement_terms(pm, x_index, y_index, &uav_position[0], h, n, expected)
    _innovation_terms(pc, h, &noise_covariance[0, 0], hp, s, n)
    distances = None
    cdef double[:, ::1] nu
    cdef double[::1] d
    cdef double[::1] w
    if m:
        innovations = _empty((m, 2))
        nu = innovations
        for i in range(m):
            nu[i, 0] = detections[i, 0] - expected[0]
            nu[i, 1] = atan2(sin(detections[i, 1] - expected[1]), cos(detections[i, 1] - expected[1]))
        w = _empty(2 * m)
        distances = _empty(m)
        d = distances
        _mahalanobis_into(&nu[0, 0], m, s, &w[0], &d[0])
        for i in range(m):
            if d[i] <= gamma and (best < 0 or d[i] < d[best]):
                best = i
    out_mean = _empty(n)
    out_cov = _empty((n, n))
    cdef double[::1] om = out_mean
    cdef double[:, ::1] oc = out_cov
    if best >= 0:
        if isinf(detections[best, 1] - expected[1]):
            raise ValueError("math domain error")      # ekf_update's: math.sin(inf)
        _kalman_update_into(pm, pc, &nu[best, 0], h, &noise_covariance[0, 0], &om[0], &oc[0, 0], n)
    else:
        for i in range(n):
            om[i] = pm[i]
        for i in range(n * n):
            (&oc[0, 0])[i] = pc[i]
    return out_mean, out_cov, distances, best
