"""The damped normal equations of bundle adjustment, solved on the reduced camera system.

Notes 4.1 (eq. 167) minimise the reprojection error over all cameras and points; each
Levenberg-Marquardt step solves

    [U + lam D_U    W          ] [dc]     [g_c]
    [W^T            V + lam D_V] [dp] = - [g_p]

where ``V`` is block diagonal (one 3 x 3 block per point). Eliminating the points (the
Schur complement: Hartley & Zisserman A6.3; Triggs et al., "Bundle adjustment - a modern
synthesis", 6.1) leaves the reduced camera system

    S dc = -g_c + W V*^-1 g_p,    S = U* - W V*^-1 W^T,

then ``dp = V*^-1 (-g_p - W^T dc)``, where ``*`` marks the damped blocks. With
``V*_i = L_i L_i^T`` (batched 3 x 3 Cholesky) and ``Z_k = W_k L_i^-T`` for observation k of
point i, ``W V*^-1 W^T = Z Z^T``. ``Z`` is scattered into dense blocks, one per chunk of
points (points sorted by the first and last camera that see them, so that a chunk touches
few cameras), and each chunk's ``Z_c Z_c^T`` is one BLAS product, added into ``S`` by
slicing (chunks laid over a camera range) or by one ``bincount`` (chunks laid over their
camera set).

Layouts. Jacobians are parameter-major, ``(n, K, 2)`` (see
:mod:`solver.projection_jacobian`), observations are sorted by camera (so one camera's rows
are one contiguous slice: ``U`` and ``g_c`` are BLAS products per camera). Camera-side
parameters are first laid out per camera ("extended" space, ``p`` per camera: pose, then
that camera's copy of the refined intrinsics), stored parameter-major as ``(p, M)``;
``ext_to_real`` maps them to the free parameters: shared intrinsics of a group add up,
fixed ones are dropped (``S = G S_ext G^T`` with a 0/1 matrix ``G``).

SciPy is imported inside the functions that need it: the add-on imports the solver at
Blender start-up.
"""

import numpy as np

#: Ceres' bounds on the Levenberg-Marquardt diagonal (min_lm_diagonal, max_lm_diagonal).
MIN_DIAGONAL = 1e-6
MAX_DIAGONAL = 1e32

#: Above this many free camera-side parameters the reduced system is assembled and
#: factorised sparse (SuperLU) instead of dense (Cholesky).
DENSE_LIMIT = 3000

#: Observations processed per block in the per-observation loops (cache-sized temporaries).
BLOCK = 4096


def cholesky3(V):
    """Batched Cholesky of symmetric 3 x 3 blocks ``(N, 3, 3)`` -> ``(l11, l21, l22, l31, l32, l33)``.

    Returns None when a block is not numerically positive definite.
    """
    a11, a21, a22 = V[:, 0, 0], V[:, 1, 0], V[:, 1, 1]
    a31, a32, a33 = V[:, 2, 0], V[:, 2, 1], V[:, 2, 2]
    if np.any(a11 <= 0):
        return None
    l11 = np.sqrt(a11)
    l21 = a21 / l11
    l31 = a31 / l11
    d2 = a22 - l21 * l21
    if np.any(d2 <= 1e-14 * a22):
        return None
    l22 = np.sqrt(d2)
    l32 = (a32 - l31 * l21) / l22
    d3 = a33 - l31 * l31 - l32 * l32
    if np.any(d3 <= 1e-14 * a33):
        return None
    return l11, l21, l22, l31, l32, np.sqrt(d3)


def forward3(L, b):
    """Solve ``L y = b`` for the lower-triangular factors of :func:`cholesky3`; ``b (3, ...)``."""
    l11, l21, l22, l31, l32, l33 = L
    y1 = b[0] / l11
    y2 = (b[1] - l21 * y1) / l22
    y3 = (b[2] - l31 * y1 - l32 * y2) / l33
    return np.stack([y1, y2, y3])


def backward3(L, y):
    """Solve ``L^T x = y``; ``y (3, ...)``."""
    l11, l21, l22, l31, l32, l33 = L
    x3 = y[2] / l33
    x2 = (y[1] - l32 * x3) / l22
    x1 = (y[0] - l21 * x2 - l31 * x3) / l11
    return np.stack([x1, x2, x3])


class ReducedCameraSystem:
    """Structure of one bundle-adjustment problem and its damped reduced camera system.

    ``obs_camera (K,)`` sorted; ``obs_point (K,)``; ``point_free (N,)`` bool; ``p`` the
    camera-side parameters per camera; ``ext_to_real (M, p)`` the free-parameter index of each
    extended camera parameter or -1; ``n_real`` the number of free camera-side parameters.
    ``linear_solver``: "auto", "dense" or "sparse"; ``schur_method``: "auto" (the cheaper by
    estimate), "chunks" or "pairs" (how ``Z Z^T`` is assembled, see :meth:`_plan`).
    """

    def __init__(
        self,
        obs_camera,
        obs_point,
        n_cameras,
        n_points,
        point_free,
        p,
        ext_to_real,
        n_real,
        linear_solver="auto",
        schur_method="auto",
    ):
        self.obs_camera = obs_camera
        self.obs_point = obs_point
        self.obs_point2 = np.repeat(obs_point, 2)  # one entry per residual row (u, v)
        self.n_cameras = n_cameras
        self.n_points = n_points
        self.p = p
        self.point_free = point_free
        self.n_real = n_real
        # extended index in the parameter-major layout: i * M + c
        ext_pm = np.ascontiguousarray(ext_to_real.T).ravel()
        self.keep = np.flatnonzero(ext_pm >= 0)
        self.keep_real = ext_pm[self.keep]
        self.injective = len(np.unique(self.keep_real)) == len(self.keep_real)
        starts = np.searchsorted(obs_camera, np.arange(n_cameras + 1))
        self.cam_segments = [
            (c, 2 * starts[c], 2 * starts[c + 1]) for c in range(n_cameras) if starts[c + 1] > starts[c]
        ]
        self.cam_starts = starts[:-1][starts[1:] > starts[:-1]]
        self.cam_ids = np.flatnonzero(starts[1:] > starts[:-1])
        if linear_solver == "auto":
            linear_solver = "dense" if n_real <= DENSE_LIMIT else "sparse"
        self.linear_solver = linear_solver
        self._Z = None
        self._plan(schur_method)

    # ------------------------------------------------------------------ structure
    def _plan(self, method):
        """Choose and prepare the assembly of ``Z Z^T``: by chunks of points or by camera pairs.

        Chunks suit long tracks (many cameras per point: dense BLAS products), camera pairs
        short ones (BAL: 4 marks per point on average); "auto" takes the cheaper estimate.
        """
        obs = np.flatnonzero(self.point_free[self.obs_point])
        chunk_seconds, size = self._estimate_chunks(obs) if method in ("auto", "chunks") else (np.inf, 1)
        pair_seconds = self._estimate_pairs(obs) if method == "auto" else np.inf
        if method == "pairs" or (method == "auto" and pair_seconds < chunk_seconds):
            self.method = "pairs"
            self._plan_pairs(obs)
        else:
            self.method = "chunks"
            self.pair_first = self.pair_second = self.pair_runs = None
            self._build_chunks(obs, size)

    def _sorted_points(self, obs):
        """Free observed points sorted by (first, last) camera; their first and last cameras."""
        pts = self.obs_point[obs]
        cams = self.obs_camera[obs]
        n = self.n_points
        first = np.full(n, np.iinfo(np.int64).max)
        last = np.full(n, -1)
        np.minimum.at(first, pts, cams)
        np.maximum.at(last, pts, cams)
        order = np.flatnonzero(self.point_free & (last >= 0))
        return order[np.lexsort((last[order], first[order]))], first, last

    def _estimate_chunks(self, obs):
        """Best chunk size and its estimated seconds per solve.

        Points are sorted by the first and last camera that see them. A chunk's block rows are
        either the contiguous camera range of its points (the product is added into ``S`` by
        slicing) or exactly its set of cameras (added by one ``bincount`` over precomputed
        indices), whichever is estimated cheaper; the chunk size is the candidate with the
        least estimated time (BLAS flops, adding into ``S``, a fixed cost per chunk).
        """
        pts = self.obs_point[obs]
        cams = self.obs_camera[obs]
        n, M, p = self.n_points, self.n_cameras, self.p
        order, first, last = self._sorted_points(obs)
        n_free = len(order)
        rank = np.full(n, -1)
        rank[order] = np.arange(n_free)
        obs_rank = rank[pts]

        def chunk_costs(size):
            starts = np.arange(0, n_free, size)
            span = np.maximum.reduceat(last[order], starts) - np.minimum.reduceat(first[order], starts) + 1.0
            key = np.unique((obs_rank // size) * M + cams)
            count = np.bincount(key // M, minlength=len(starts)).astype(float)
            cols = 3.0 * np.minimum(size, n_free - starts)
            range_cost = (span * p) ** 2 * (cols / 5e9 + 3e-9)
            set_cost = (count * p) ** 2 * (cols / 5e9 + 1.2e-8) + 1e-5
            return span, count, cols, range_cost, set_cost

        best = None
        if n_free:
            for size in sorted({c for c in (16, 32, 64, 128, 256, 512, 1024, 2048, 4096) if c < n_free} | {n_free}):
                span, count, cols, range_cost, set_cost = chunk_costs(size)
                if (np.minimum(span, count) * p * cols).max() > 2e7:  # one chunk's Z below ~160 MB
                    continue
                seconds = (np.minimum(range_cost, set_cost) + 3e-5).sum()
                if best is None or seconds < best[0]:
                    best = (seconds, size)
        return best if best else (np.inf, max(n_free, 1))

    def _build_chunks(self, obs, size):
        """Index arrays that scatter ``Z`` into the chunks' dense blocks."""
        n, M, p = self.n_points, self.n_cameras, self.p
        order, first, last = self._sorted_points(obs)
        n_free = len(order)
        rank = np.full(n, -1)
        rank[order] = np.arange(n_free)
        obs_rank = rank[self.obs_point[obs]]
        chunk_of_obs = obs_rank // size
        by_chunk = np.argsort(chunk_of_obs, kind="stable")
        bounds = np.searchsorted(chunk_of_obs[by_chunk], np.arange(0, n_free + size, size) // size)
        K = len(self.obs_camera)
        i = np.arange(p)[:, None, None]
        j = np.arange(3)[None, :, None]
        chunks, src, dst, set_index = [], [], [], []
        offset = 0
        for number, start in enumerate(range(0, n_free, size)):
            members = order[start : start + size]
            o = obs[by_chunk[bounds[number] : bounds[number + 1]]]
            chunk_cams = np.unique(self.obs_camera[o])
            c0, c1 = int(first[members].min()), int(last[members].max()) + 1
            npts = len(members)
            cols = 3.0 * npts
            use_range = (c1 - c0) ** 2 * (cols / 5e9 + 3e-9) <= len(chunk_cams) ** 2 * (cols / 5e9 + 1.2e-8) + 1e-5
            if use_range:
                rows_cams = np.arange(c0, c1)
                local_cam = self.obs_camera[o] - c0
            else:
                rows_cams = chunk_cams
                local_cam = np.searchsorted(chunk_cams, self.obs_camera[o])
            mc = len(rows_cams)
            local_pt = rank[self.obs_point[o]] - start
            # Z is (p, 3, K); the chunk block is (p, mc, 3, npts): rows (i, camera), cols (j, point)
            src.append(((i * 3 + j) * K + o[None, None, :]).ravel())
            dst.append(
                (offset + ((i * mc + local_cam[None, None, :]) * 3 + j) * npts + local_pt[None, None, :]).ravel()
            )
            ext_rows = (np.arange(p)[:, None] * M + rows_cams[None, :]).ravel()  # parameter-major
            if not use_range:
                set_index.append((ext_rows[:, None] * (p * M) + ext_rows[None, :]).ravel())
            chunks.append((offset, mc, npts, (c0, c1) if use_range else None, ext_rows))
            offset += p * mc * 3 * npts
        self.chunks = chunks
        self.chunk_size = size
        src = np.concatenate(src) if src else np.zeros(0, np.int64)
        dst = np.concatenate(dst) if dst else np.zeros(0, np.int64)
        by_source = np.argsort(src, kind="stable")  # sequential reads: the scatter runs faster
        self.z_src, self.z_dst = src[by_source], dst[by_source]
        self.z_buffer = np.zeros(offset)
        self.set_index = np.concatenate(set_index) if set_index else None

    def _estimate_pairs(self, obs):
        """Estimated seconds per solve of the camera-pair assembly (see :meth:`_plan_pairs`)."""
        p, M = self.p, self.n_cameras
        track = np.bincount(self.obs_point[obs], minlength=self.n_points).astype(float)
        n_pairs = (track * (track - 1) / 2).sum()
        n_runs = min(M * (M - 1) / 2, n_pairs)
        return n_pairs * (6 * p * 3e-9 + 3 * p * p * 0.4e-9) + n_runs * 2e-5 + len(obs) * 3 * p * 1e-9

    def _plan_pairs(self, obs):
        """Camera-pair plan: every pair of observations of one point, grouped by camera pair.

        ``S_ab = sum over points seen by cameras a and b of Z_a,i Z_b,i^T`` is one BLAS product
        per camera pair over the gathered shared points (the diagonal blocks come straight
        from each camera's contiguous slice).
        """
        M = self.n_cameras
        by_point = obs[np.lexsort((self.obs_camera[obs], self.obs_point[obs]))]
        pts = self.obs_point[by_point]
        starts = np.flatnonzero(np.r_[True, pts[1:] != pts[:-1]]) if len(pts) else np.zeros(0, int)
        lengths = np.diff(np.r_[starts, len(pts)])
        first, second = [], []
        for length in np.unique(lengths[lengths >= 2]):
            rows = starts[lengths == length][:, None] + np.arange(length)[None, :]
            a, b = np.triu_indices(length, 1)
            first.append(by_point[rows[:, a]].ravel())
            second.append(by_point[rows[:, b]].ravel())
        first = np.concatenate(first) if first else np.zeros(0, np.int64)
        second = np.concatenate(second) if second else np.zeros(0, np.int64)
        ca, cb = self.obs_camera[first], self.obs_camera[second]  # ca < cb: sorted, no duplicates
        order = np.lexsort((cb, ca))
        first, second, ca, cb = first[order], second[order], ca[order], cb[order]
        key = ca * M + cb
        run_starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]]) if len(key) else np.zeros(0, int)
        run_ends = np.r_[run_starts[1:], len(key)]
        self.pair_first, self.pair_second = first, second
        self.pair_runs = [(int(ca[a]), int(cb[a]), int(a), int(b)) for a, b in zip(run_starts, run_ends, strict=True)]

    # ------------------------------------------------------------------ per Jacobian
    def linearize(self, J_camera, J_point, residuals, weights=None):
        """Accumulate ``U``, ``V``, the gradient and keep the Jacobian for :meth:`solve`.

        ``J_camera (p, K, 2)``, ``J_point (3, K, 2)`` (zero for fixed points), ``residuals (K, 2)``,
        ``weights (K,)`` IRLS weights of the robust loss (None: all 1).
        """
        M, N, p = self.n_cameras, self.n_points, self.p
        K2 = 2 * len(residuals)
        Jc = J_camera.reshape(p, K2)
        Jp = J_point.reshape(3, K2)
        r = residuals.reshape(K2)
        if weights is not None:
            sw = np.repeat(np.sqrt(weights), 2)
            Jc = Jc * sw
            Jp = Jp * sw
            r = r * sw
        U = np.zeros((M, p, p))
        gc = np.zeros((M, p))
        for c, a, b in self.cam_segments:
            seg = Jc[:, a:b]
            U[c] = seg @ seg.T
            gc[c] = seg @ r[a:b]
        pts = self.obs_point2
        V = np.empty((N, 3, 3))
        for i, j in ((0, 0), (1, 0), (1, 1), (2, 0), (2, 1), (2, 2)):
            V[:, i, j] = np.bincount(pts, weights=Jp[i] * Jp[j], minlength=N)
            V[:, j, i] = V[:, i, j]
        gp = np.stack([np.bincount(pts, weights=Jp[i] * r, minlength=N) for i in range(3)])  # (3, N)
        fixed = ~self.point_free
        V[fixed] = np.eye(3)
        gp[:, fixed] = 0.0
        self.Jc, self.Jp = Jc, Jp
        self.V, self.gp = V, gp
        self.U = U
        # free-parameter gradient and U (parameter-major extended layout i * M + c)
        g_ext = gc.T.ravel()
        self.gc = np.bincount(self.keep_real, weights=g_ext[self.keep], minlength=self.n_real)
        if self.linear_solver == "dense":
            S4 = np.zeros((p, M, p, M))
            cams = np.arange(M)
            S4[:, cams, :, cams] = U
            U_ext = S4.reshape(p * M, p * M)
        else:
            import scipy.sparse

            ext = np.arange(p)[None, :] * M + np.arange(M)[:, None]  # (M, p)
            rows = np.repeat(ext, p, axis=1).ravel()
            cols = np.tile(ext, (1, p)).ravel()
            U_ext = scipy.sparse.csr_matrix((U.ravel(), (rows, cols)), shape=(p * M, p * M))
        self.U_real = self._reduce(U_ext)
        diag = self.U_real.diagonal() if self.linear_solver == "sparse" else np.diag(self.U_real)
        self.diag_U = np.clip(diag, MIN_DIAGONAL, MAX_DIAGONAL)
        self.diag_V = np.clip(np.diagonal(V, axis1=1, axis2=2), MIN_DIAGONAL, MAX_DIAGONAL).T.copy()  # (3, N)
        self.diag_V[:, fixed] = 0.0

    def gradient(self):
        """The free parameters' gradient ``J^T r``: camera side, then points (point-major)."""
        return np.concatenate([self.gc, self.gp.T[self.point_free].ravel()])

    def diagonal(self):
        """The clamped diagonal of ``J^T J`` in the order of :meth:`gradient`."""
        return np.concatenate([self.diag_U, self.diag_V.T[self.point_free].ravel()])

    def _reduce(self, S_ext):
        """``G S_ext G^T``: extended (parameter-major) -> free parameters, dense or sparse."""
        keep, real = self.keep, self.keep_real
        n = self.n_real
        if self.linear_solver == "dense":
            if self.injective:
                S = np.empty((n, n))
                S[np.ix_(real, real)] = S_ext[np.ix_(keep, keep)]
                return S
            import scipy.sparse

            G = scipy.sparse.csr_matrix((np.ones(len(keep)), (real, keep)), shape=(n, S_ext.shape[0]))
            return np.asarray(G @ np.asarray(G @ S_ext).T)
        import scipy.sparse

        G = scipy.sparse.csr_matrix((np.ones(len(keep)), (real, keep)), shape=(n, S_ext.shape[0]))
        S_ext = scipy.sparse.csr_matrix(S_ext) if isinstance(S_ext, np.ndarray) else S_ext
        return (G @ S_ext @ G.T).tocsc()

    # ------------------------------------------------------------------ per damping
    def solve(self, lam):
        """Solve the damped system for ``lam``.

        Returns ``(dc (n_real,), dp (N, 3), predicted_decrease)`` or None when the damped
        system is not numerically positive definite (the caller then raises ``lam``).
        """
        M, N, p = self.n_cameras, self.n_points, self.p
        Vd = self.V.copy()
        idx = np.arange(3)
        Vd[:, idx, idx] += lam * self.diag_V.T
        L = cholesky3(Vd)
        if L is None:
            return None
        K = len(self.obs_camera)
        if self._Z is None:
            self._Z = np.empty((p, 3, K))
        Z = self._Z
        zy = np.empty((p, K))
        y = forward3(L, self.gp)  # (3, N)
        for a in range(0, K, BLOCK):
            b = min(a + BLOCK, K)
            pts = self.obs_point[a:b]
            Lk = tuple(f[pts][:, None] for f in L)
            Jq = forward3(Lk, self.Jp[:, 2 * a : 2 * b].reshape(3, b - a, 2))  # rows of J_p L^-T
            Jc = self.Jc[:, 2 * a : 2 * b].reshape(p, b - a, 2)
            Zb = Z[:, :, a:b]
            np.multiply(Jc[:, None, :, 0], Jq[None, :, :, 0], out=Zb)
            Zb += Jc[:, None, :, 1] * Jq[None, :, :, 1]  # Z_k = W_k L_i^-T
            yk = y[:, pts]
            zy[:, a:b] = Zb[:, 0] * yk[0] + Zb[:, 1] * yk[1] + Zb[:, 2] * yk[2]
        zy_cam = np.zeros((p, M))
        if K:
            zy_cam[:, self.cam_ids] = np.add.reduceat(zy, self.cam_starts, axis=1)
        rhs = -self.gc + np.bincount(self.keep_real, weights=zy_cam.ravel()[self.keep], minlength=self.n_real)
        S = self._schur(Z, lam)
        dc = self._factor_solve(S, rhs)
        if dc is None:
            return None
        dc_ext = np.zeros(p * M)
        dc_ext[self.keep] = dc[self.keep_real]
        dc_pm = dc_ext.reshape(p, M)
        ztdc = np.empty((3, K))
        for a in range(0, K, BLOCK):
            b = min(a + BLOCK, K)
            dc_obs = dc_pm[:, self.obs_camera[a:b]]
            Zb = Z[:, :, a:b]
            acc = Zb[0] * dc_obs[0]
            for i in range(1, p):
                acc += Zb[i] * dc_obs[i]
            ztdc[:, a:b] = acc  # Z_k^T dc
        back = np.stack([np.bincount(self.obs_point, weights=ztdc[j], minlength=N) for j in range(3)])
        dp = -backward3(L, y + back).T  # (N, 3)
        dp[~self.point_free] = 0.0
        step = np.concatenate([dc, dp[self.point_free].ravel()])
        predicted = 0.5 * (-(self.gradient() @ step) + lam * (step * self.diagonal()) @ step)
        return dc, dp, predicted

    def _schur(self, Z, lam):
        """``G (U_ext - Z Z^T) G^T + lam D_U`` for the current ``Z (p, 3, K)``."""
        p, M = self.p, self.n_cameras
        n_ext = p * M
        if self.method == "pairs":
            return self._schur_pairs(Z, lam)
        buffer = self.z_buffer
        buffer[self.z_dst] = Z.ravel()[self.z_src]
        blocks = []
        if self.linear_solver == "dense":
            S4 = np.zeros((p, M, p, M))
            for offset, mc, npts, span, _ in self.chunks:
                Zc = buffer[offset : offset + p * mc * 3 * npts].reshape(p * mc, 3 * npts)
                block = Zc @ Zc.T
                if span is None:
                    blocks.append(block.ravel())
                else:
                    S4[:, span[0] : span[1], :, span[0] : span[1]] -= block.reshape(p, mc, p, mc)
            S_ext = S4.reshape(n_ext, n_ext)
            if blocks:
                S_ext -= np.bincount(self.set_index, weights=np.concatenate(blocks), minlength=n_ext * n_ext).reshape(
                    n_ext, n_ext
                )
            S = self._reduce(S_ext)
            S += self.U_real
            S[np.diag_indices_from(S)] += lam * self.diag_U
            return S
        import scipy.sparse

        rows, cols, vals = [], [], []
        for offset, mc, npts, _, ext_rows in self.chunks:
            Zc = buffer[offset : offset + p * mc * 3 * npts].reshape(p * mc, 3 * npts)
            rows.append(np.repeat(ext_rows, len(ext_rows)))
            cols.append(np.tile(ext_rows, len(ext_rows)))
            vals.append(-(Zc @ Zc.T).ravel())
        if rows:
            S_ext = scipy.sparse.coo_matrix(
                (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n_ext, n_ext)
            ).tocsr()
        else:
            S_ext = scipy.sparse.csr_matrix((n_ext, n_ext))
        return (self._reduce(S_ext) + self.U_real + scipy.sparse.diags(lam * self.diag_U)).tocsc()

    def _schur_pairs(self, Z, lam):
        """:meth:`_schur` by camera pairs (see :meth:`_plan_pairs`)."""
        p, M = self.p, self.n_cameras
        n_ext = p * M
        # observation-major copy (K, 3, p): a gathered set of observations is then a
        # contiguous (3 n, p) matrix for BLAS
        ZT = np.ascontiguousarray(Z.transpose(2, 1, 0))
        free = self.point_free[self.obs_point]
        if not free.all():
            ZT[~free] = 0.0  # (their J_point is zero anyway)
        blocks = {}
        starts = np.searchsorted(self.obs_camera, np.arange(M + 1))
        for c in range(M):
            a, b = starts[c], starts[c + 1]
            if b > a:
                Zc = ZT[a:b].reshape(-1, p)
                blocks[(c, c)] = Zc.T @ Zc
        A_all = ZT[self.pair_first]
        B_all = ZT[self.pair_second]
        for ca, cb, a, b in self.pair_runs:
            blocks[(ca, cb)] = A_all[a:b].reshape(-1, p).T @ B_all[a:b].reshape(-1, p)
        if self.linear_solver == "dense":
            S4 = np.zeros((p, M, p, M))
            for (ca, cb), block in blocks.items():
                S4[:, ca, :, cb] -= block
                if ca != cb:
                    S4[:, cb, :, ca] -= block.T
            S = self._reduce(S4.reshape(n_ext, n_ext))
            S += self.U_real
            S[np.diag_indices_from(S)] += lam * self.diag_U
            return S
        import scipy.sparse

        rows, cols, vals = [], [], []
        ar = np.arange(p) * M
        for (ca, cb), block in blocks.items():
            r, c = np.meshgrid(ar + ca, ar + cb, indexing="ij")
            rows.append(r.ravel())
            cols.append(c.ravel())
            vals.append(-block.ravel())
            if ca != cb:
                rows.append(c.ravel())
                cols.append(r.ravel())
                vals.append(-block.ravel())
        S_ext = scipy.sparse.coo_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n_ext, n_ext)
        ).tocsr()
        return (self._reduce(S_ext) + self.U_real + scipy.sparse.diags(lam * self.diag_U)).tocsc()

    def _factor_solve(self, S, rhs):
        """Solve ``S x = rhs``; None when ``S`` is not (numerically) positive definite."""
        if self.n_real == 0:
            return np.zeros(0)
        if self.linear_solver == "dense":
            import scipy.linalg

            try:
                factor = scipy.linalg.cho_factor(S, lower=False, overwrite_a=True, check_finite=False)
            except (np.linalg.LinAlgError, ValueError):
                return None
            x = scipy.linalg.cho_solve(factor, rhs, check_finite=False)
        else:
            import scipy.sparse.linalg

            try:
                x = scipy.sparse.linalg.splu(S, permc_spec="MMD_AT_PLUS_A").solve(rhs)
            except (RuntimeError, ValueError):
                return None
        return x if np.all(np.isfinite(x)) else None
