//! Direct coincidence counting around a predicted peak: the kernel that acquisition refines
//! with and that tracking runs on every interval.

/// One of the two cross-correlations of a link (model.md section 1).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Direction {
    /// `c_AB`: A local tag i, B remote tag j, `T = t_B(j) - t_A(i)`, peak at `T_AB`.
    AB,
    /// `c_BA`: B local tag i, A remote tag j, `T = t_A(j) - t_B(i)`, peak at `T_BA`.
    BA,
}

/// A peak's position as a straight line in B's tag time (model.md section 1: both peaks are
/// referred to B's tag times; to first order they move at `v_rad/c +- y`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PeakLine {
    /// The reference time on B's clock, in ps.
    pub ref_time_ps: i64,
    /// The peak position (`T_AB` or `T_BA`) at `ref_time_ps`, in ps.
    pub offset_ps: f64,
    /// The peak's drift `dT/ds` (dimensionless, ps per ps).
    pub drift: f64,
}

impl PeakLine {
    /// The peak position at B time `s_ps`, in ps.
    pub fn at(&self, s_ps: i64) -> f64 {
        self.offset_ps + self.drift * (s_ps - self.ref_time_ps) as f64
    }

    /// The same line, referred to another B time.
    pub fn rebased(&self, ref_time_ps: i64) -> PeakLine {
        PeakLine {
            ref_time_ps,
            offset_ps: self.at(ref_time_ps),
            drift: self.drift,
        }
    }
}

/// A peak's position as a parabola in B's tag time: a [`PeakLine`] plus a curvature, for
/// links whose range accelerates (a LEO pass reaches about 100 m/s^2, so the peaks bend by
/// `a u^2 / (2 c)`, 17 ns after 1 s).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Curve {
    /// Offset and drift at `line.ref_time_ps`.
    pub line: PeakLine,
    /// Half the drift's rate of change, in 1/ps: `T(s) = offset + drift u + curv u^2`,
    /// `u = s - ref` in ps.
    pub curv: f64,
}

impl Curve {
    /// A straight line.
    pub fn straight(line: PeakLine) -> Curve {
        Curve { line, curv: 0.0 }
    }

    /// The peak position at B time `s_ps`, in ps.
    #[inline]
    pub fn at(&self, s_ps: i64) -> f64 {
        let u = (s_ps - self.line.ref_time_ps) as f64;
        self.line.offset_ps + u * (self.line.drift + self.curv * u)
    }

    /// The drift `dT/ds` at `s_ps`.
    pub fn drift_at(&self, s_ps: i64) -> f64 {
        self.line.drift + 2.0 * self.curv * (s_ps - self.line.ref_time_ps) as f64
    }

    /// The same curve, referred to another B time.
    pub fn rebased(&self, ref_time_ps: i64) -> Curve {
        Curve {
            line: PeakLine {
                ref_time_ps,
                offset_ps: self.at(ref_time_ps),
                drift: self.drift_at(ref_time_ps),
            },
            curv: self.curv,
        }
    }
}

/// 1.5 * 2^52: adding it to a double of magnitude below 2^50 rounds that to an integer, which
/// the sum then holds in the low bits of its representation.
const ROUND_MAGIC: f64 = 6_755_399_441_055_744.0;

/// Magnitude below which [`round_small`] is exact: 2^50.
const ROUND_SMALL_LIMIT: f64 = 1_125_899_906_842_624.0;

/// `x` rounded to an integer (ties to even), as a double and as an integer, for
/// `|x| < ROUND_SMALL_LIMIT`: two additions and a bit cast, where a conversion instruction
/// has to be checked for saturation and converted back.
#[inline(always)]
fn round_small(x: f64) -> (f64, i64) {
    let r = x + ROUND_MAGIC;
    (
        r - ROUND_MAGIC,
        r.to_bits() as i64 - ROUND_MAGIC.to_bits() as i64,
    )
}

/// `floor(x)` as an integer, without a libm call (baseline x86-64 has no rounding
/// instruction, and this runs twice per remote tag). `x` must be within the i64 range.
#[inline(always)]
fn floor_i64(x: f64) -> i64 {
    if x.abs() < ROUND_SMALL_LIMIT {
        let (xr, i) = round_small(x);
        i - i64::from(x < xr)
    } else {
        let i = x as i64;
        i - i64::from(x < i as f64)
    }
}

/// `ceil(x)` as an integer, like [`floor_i64`].
#[inline(always)]
fn ceil_i64(x: f64) -> i64 {
    if x.abs() < ROUND_SMALL_LIMIT {
        let (xr, i) = round_small(x);
        i + i64::from(x > xr)
    } else {
        let i = x as i64;
        i + i64::from(x > i as f64)
    }
}

/// How far ahead [`advance`] skips in one step, and the size of its branch-free search.
const STRIDE: usize = 16;

/// First index at or after `start` whose tag is `>= target`.
///
/// The tag-by-tag path of [`scan_blocks`] (a block that does not fit its search span, and the
/// last few remote tags): strides of 16 while the whole stride is below the target, then a
/// branch-free bisection of the last stride.
#[inline(always)]
fn advance(tags: &[u64], start: usize, target: u64) -> usize {
    let mut k = start;
    while k + STRIDE < tags.len() && tags[k + STRIDE] < target {
        k += STRIDE;
    }
    if k + STRIDE < tags.len() {
        // The answer is in [k, k + STRIDE]; every tag before `base` is below the target.
        let mut base = k;
        let mut step = STRIDE / 2;
        while step > 0 {
            base += step * usize::from(tags[base + step - 1] < target);
            step /= 2;
        }
        base + usize::from(tags[base] < target)
    } else {
        k + tags[k..].partition_point(|&t| t < target)
    }
}

/// Remote tags whose local lower bounds are searched together (see [`scan_into`]).
const BLOCK: usize = 8;

/// One remote tag's window in the local stream: its candidates are the local tags from the
/// first at or after `lo_ps` while they are at most `hi_ps`. `lo_ps` is already clamped at 0
/// and raised to the running maximum of the previous windows' starts (see [`scan_into`]);
/// `pred_ps` is what [`Geometry::pair`] needs.
#[derive(Clone, Copy, Default)]
struct Window {
    lo_ps: u64,
    hi_ps: i64,
    pred_ps: f64,
}

/// A direction's pair geometry about a predicted curve, for [`scan_into`].
trait Geometry: Copy {
    /// `(lo, hi, pred)`: the local partners of remote tag `r` are in `[lo, hi]`; `pred` is
    /// passed on to [`Geometry::pair`].
    fn window(self, r: u64) -> (i64, i64, f64);
    /// The B time `s` and residual `e` of the pair of remote tag `r` and local tag `l`.
    fn pair(self, r: u64, pred: f64, l: u64) -> (i64, f64);
}

/// `c_AB`: B remote tag `r` (its own B time), A local partner near `r - T(r)`.
#[derive(Clone, Copy)]
struct AbGeometry {
    ref_ps: i64,
    off: f64,
    drift: f64,
    curv: f64,
    half_ps: f64,
}

impl Geometry for AbGeometry {
    #[inline(always)]
    fn window(self, r: u64) -> (i64, i64, f64) {
        // The local partner of r sits at r - T(r); the window is [r - T - h, r - T + h].
        let u = (r as i64 - self.ref_ps) as f64;
        let t = self.off + u * (self.drift + self.curv * u);
        let lo_t = r as i64 - floor_i64(t + self.half_ps);
        let hi_t = r as i64 - ceil_i64(t - self.half_ps);
        (lo_t, hi_t, t)
    }

    #[inline(always)]
    fn pair(self, r: u64, t: f64, l: u64) -> (i64, f64) {
        (r as i64, (r as i64 - l as i64) as f64 - t)
    }
}

/// `c_BA`: A remote tag `r`, B local partner `l` (whose B time is `s`) solving `l + T(l) = r`.
#[derive(Clone, Copy)]
struct BaGeometry {
    ref_ps: i64,
    off: f64,
    drift: f64,
    curv: f64,
    half_ps: f64,
    /// `1 / (1 + drift)`.
    inv: f64,
}

impl Geometry for BaGeometry {
    #[inline(always)]
    fn window(self, r: u64) -> (i64, i64, f64) {
        // Linear in u = l - ref, then one Newton step for the curvature.
        let v = (r as i64 - self.ref_ps) as f64 - self.off;
        let u0 = v * self.inv;
        let slope = 1.0 + self.drift + 2.0 * self.curv * u0;
        let u = u0 - self.curv * u0 * u0 / slope;
        let h = self.half_ps / slope.abs();
        let lo_t = self.ref_ps + ceil_i64(u - h);
        let hi_t = self.ref_ps + floor_i64(u + h);
        (lo_t, hi_t, 0.0)
    }

    #[inline(always)]
    fn pair(self, r: u64, _: f64, l: u64) -> (i64, f64) {
        let l = l as i64;
        let ul = (l - self.ref_ps) as f64;
        let t = self.off + ul * (self.drift + self.curv * ul);
        (l, (r as i64 - l) as f64 - t)
    }
}

/// What [`scan_into`] keeps of a pair.
pub(crate) trait Candidate: Copy + Default {
    /// From the pair's B time and residual, in ps.
    fn from_pair(s_ps: i64, e_ps: f64) -> Self;
}

/// The residual only.
impl Candidate for f64 {
    #[inline(always)]
    fn from_pair(_: i64, e_ps: f64) -> f64 {
        e_ps
    }
}

/// B time and residual.
impl Candidate for (i64, f64) {
    #[inline(always)]
    fn from_pair(s_ps: i64, e_ps: f64) -> (i64, f64) {
        (s_ps, e_ps)
    }
}

/// Lower bounds of `BLOCK` sorted targets in `w`, searched together: the searches are
/// independent, so their loads overlap instead of forming one chain per remote tag, and they
/// are branch-free, so that the data-dependent comparisons cost no mispredicted branch.
///
/// Every target must be at most the tag just past `w` (the caller checks), so each answer is
/// in `0..=S`. `S` is a power of two; the index mask only lets the compiler see that every
/// index is in bounds (it never changes an index).
#[inline(always)]
fn block_lower_bounds<const S: usize>(w: &[u64; S], wins: &[Window; BLOCK]) -> [usize; BLOCK] {
    let mut base = [0usize; BLOCK];
    let mut step = S / 2;
    while step > 0 {
        for (b, win) in base.iter_mut().zip(wins) {
            *b += step * usize::from(w[(*b + step - 1) & (S - 1)] < win.lo_ps);
        }
        step /= 2;
    }
    for (b, win) in base.iter_mut().zip(wins) {
        *b += usize::from(w[*b & (S - 1)] < win.lo_ps);
    }
    base
}

/// Appends to `out` every candidate of remote tag `r` in `win`, from local index `j` on,
/// whose B time is in `[s_lo, s_hi)`: the general (branchy) path.
#[inline]
fn emit_all<G: Geometry, C: Candidate>(
    geo: G,
    r: u64,
    win: &Window,
    local: &[u64],
    j: usize,
    (s_lo, s_hi): (i64, i64),
    out: &mut Vec<C>,
) {
    for &l in local[j.min(local.len())..]
        .iter()
        .take_while(|&&l| l as i64 <= win.hi_ps)
    {
        let (s, e) = geo.pair(r, win.pred_ps, l);
        if s >= s_lo && s < s_hi {
            out.push(C::from_pair(s, e));
        }
    }
}

/// How far ahead of the search [`scan_blocks`] reads the local stream, one tag per cache line,
/// in tags.
///
/// When remote tags are sparse in the local stream (AB on the default workload: 14 local
/// tags per remote one, search span 256), a block's search probes a few scattered lines of a
/// 2 KiB stretch, which the hardware prefetchers do not take for a stream, so every block
/// waited for memory: the local channel is A's, scanned an offset range (0.1 s) after it
/// arrived, by when it is out of the caches. A plain load of every line 8 KiB ahead is a
/// stream they follow, and it halved AB's scan (5 to 2.6 ms per second of data). With
/// denser remote tags (BA: 2.8 local tags per remote one, span 64) the blocks are close
/// enough to stream by themselves, and the extra loads cost 5 %. (A prefetch instruction
/// gains no more here, and needs `unsafe`.)
const TOUCH_AHEAD_TAGS: usize = 1024;

/// Smallest search span of [`scan_blocks`] that reads ahead ([`TOUCH_AHEAD_TAGS`]).
const TOUCH_MIN_SPAN: usize = 128;

/// Tags in a 64-byte cache line.
const TAGS_PER_LINE: usize = 8;

/// The kernel of [`scan_into`], for a search span of `S` local tags.
///
/// Remote tags go in blocks of [`BLOCK`]: their windows first, then their lower bounds in the
/// local stream by [`block_lower_bounds`] over the `S` local tags after the previous block's
/// last bound, then their candidates. A window holds about one local tag, so the first
/// candidate of each remote tag is written and kept or dropped without a branch; a block in
/// which some window holds a second tag is emitted again tag by tag, and a block that does
/// not fit in `S` local tags falls back to [`advance`], tag by tag. Both exceptions are rare
/// and give the same candidates in the same order.
fn scan_blocks<G: Geometry, C: Candidate, const S: usize>(
    remote: &[u64],
    local: &[u64],
    geo: G,
    (s_lo, s_hi): (i64, i64),
    out: &mut Vec<C>,
) {
    let Some(&first) = remote.first() else {
        return;
    };
    let mut lo_max = geo.window(first).0.max(0) as u64;
    let mut k = local.partition_point(|&t| t < lo_max);
    let (mut touched, mut touch) = (k, 0u64);
    let window = |r: u64| {
        let (lo_ps, hi_ps, pred_ps) = geo.window(r);
        Window {
            lo_ps: lo_ps.max(0) as u64,
            hi_ps,
            pred_ps,
        }
    };
    // Local positions never move back (as with `advance` from the previous position), so a
    // window that starts before an earlier one's start is taken from there.
    let mut no_step_back = |win: &mut Window| {
        lo_max = lo_max.max(win.lo_ps);
        win.lo_ps = lo_max;
    };
    let blocks = remote.chunks_exact(BLOCK);
    let rest = blocks.remainder();
    for block in blocks {
        let block: &[u64; BLOCK] = block.try_into().expect("BLOCK tags");
        let mut wins: [Window; BLOCK] = std::array::from_fn(|i| window(block[i]));
        wins.iter_mut().for_each(&mut no_step_back);
        if S >= TOUCH_MIN_SPAN {
            // One load per cache line, TOUCH_AHEAD_TAGS ahead: see TOUCH_AHEAD_TAGS.
            let until = (k + TOUCH_AHEAD_TAGS).min(local.len());
            while touched < until {
                touch ^= local[touched];
                touched += TAGS_PER_LINE;
            }
        }
        if k + S + 1 < local.len() && local[k + S] >= wins[BLOCK - 1].lo_ps {
            let w: &[u64; S] = local[k..k + S].try_into().expect("S tags");
            let bounds = block_lower_bounds(w, &wins);
            // Every first candidate is written, and the count advances past the kept ones:
            // the block's kept candidates end up first, in order.
            let mut staged = [C::default(); BLOCK];
            let mut kept = 0;
            let mut more = false;
            for ((&r, win), &b) in block.iter().zip(&wins).zip(&bounds) {
                let j = k + b;
                let l = local[j];
                let (s, e) = geo.pair(r, win.pred_ps, l);
                staged[kept] = C::from_pair(s, e);
                kept += usize::from((l as i64 <= win.hi_ps) & (s >= s_lo) & (s < s_hi));
                more |= local[j + 1] as i64 <= win.hi_ps;
            }
            if more {
                for ((&r, win), &b) in block.iter().zip(&wins).zip(&bounds) {
                    emit_all(geo, r, win, local, k + b, (s_lo, s_hi), out);
                }
            } else {
                // All BLOCK, then the extra ones off: a fixed-size copy, no branch on `kept`.
                let len = out.len();
                out.extend_from_slice(&staged);
                out.truncate(len + kept);
            }
            k += bounds[BLOCK - 1];
        } else {
            for (&r, win) in block.iter().zip(&wins) {
                k = advance(local, k, win.lo_ps);
                emit_all(geo, r, win, local, k, (s_lo, s_hi), out);
            }
        }
    }
    for &r in rest {
        let mut win = window(r);
        no_step_back(&mut win);
        k = advance(local, k, win.lo_ps);
        emit_all(geo, r, &win, local, k, (s_lo, s_hi), out);
    }
    // The read-ahead loads must not be optimised away.
    std::hint::black_box(touch);
}

/// [`scan_blocks`] with the search span that the remote tags' spacing in the local stream
/// needs: a block's [`BLOCK`] remote tags must fit in `S` local tags, bar a rare fallback.
fn scan_dispatch<G: Geometry, C: Candidate>(
    remote: &[u64],
    local: &[u64],
    geo: G,
    s_range: (i64, i64),
    out: &mut Vec<C>,
) {
    let (Some(&r0), Some(&r1)) = (remote.first(), remote.last()) else {
        return;
    };
    let at = |r: u64| local.partition_point(|&t| t < geo.window(r).0.max(0) as u64);
    let per_remote = at(r1).saturating_sub(at(r0)) as f64 / remote.len() as f64;
    // A block spans the local tags of BLOCK remote gaps: for exponential gaps, mean m and
    // variance BLOCK (p + p^2); S covers the mean plus three standard deviations.
    let m = BLOCK as f64 * per_remote;
    let need = m + 3.0 * (BLOCK as f64 * (per_remote + per_remote * per_remote)).sqrt();
    match need as usize {
        0..16 => scan_blocks::<G, C, 16>(remote, local, geo, s_range, out),
        16..32 => scan_blocks::<G, C, 32>(remote, local, geo, s_range, out),
        32..64 => scan_blocks::<G, C, 64>(remote, local, geo, s_range, out),
        64..128 => scan_blocks::<G, C, 128>(remote, local, geo, s_range, out),
        128..256 => scan_blocks::<G, C, 256>(remote, local, geo, s_range, out),
        _ => scan_blocks::<G, C, 512>(remote, local, geo, s_range, out),
    }
}

/// Appends to `out`, for every tag pair of `dir` whose residual `e = T - curve.at(s)`
/// satisfies `|e| <= half_ps` and whose B time `s` is in `s_range_ps` (`[lo, hi)`), the pair
/// as a [`Candidate`]. `T = t_remote - t_local` is the pair's time difference.
///
/// The loop always runs over the *remote* channel (sparse after channel loss) and moves
/// forward through the local one ([`scan_blocks`]):
/// - AB: `remote` = B remote (s = its tag), `local` = A local;
/// - BA: `remote` = A remote, `local` = B local (s = the local tag).
///
/// Pairs come in increasing order of the remote tag, then of the local one. Only remote tags
/// in `remote_range_ps` are used. All times stay integers until they are differences, so runs
/// of any length keep sub-ps precision.
pub(crate) fn scan_into<C: Candidate>(
    dir: Direction,
    (remote, local): (&[u64], &[u64]),
    curve: &Curve,
    half_ps: f64,
    (remote_lo_ps, remote_hi_ps): (i64, i64),
    s_range_ps: (i64, i64),
    out: &mut Vec<C>,
) {
    let lo_r = remote_lo_ps.max(0) as u64;
    let hi_r = remote_hi_ps.max(0) as u64;
    let first = remote.partition_point(|&t| t < lo_r);
    let last = first + remote[first..].partition_point(|&t| t < hi_r);
    let remote = &remote[first..last];
    let (ref_ps, off, drift, curv) = (
        curve.line.ref_time_ps,
        curve.line.offset_ps,
        curve.line.drift,
        curve.curv,
    );
    match dir {
        Direction::AB => {
            let geo = AbGeometry {
                ref_ps,
                off,
                drift,
                curv,
                half_ps,
            };
            scan_dispatch(remote, local, geo, s_range_ps, out);
        }
        Direction::BA => {
            let geo = BaGeometry {
                ref_ps,
                off,
                drift,
                curv,
                half_ps,
                inv: 1.0 / (1.0 + drift),
            };
            scan_dispatch(remote, local, geo, s_range_ps, out);
        }
    }
}

/// Calls `f(s_ps, e_ps)` for every pair that [`scan_into`] finds, in its order, with no
/// restriction on `s`.
pub(crate) fn scan<F: FnMut(i64, f64)>(
    dir: Direction,
    streams: (&[u64], &[u64]),
    curve: &Curve,
    half_ps: f64,
    remote_range_ps: (i64, i64),
    mut f: F,
) {
    let mut pairs: Vec<(i64, f64)> = Vec::new();
    scan_into(
        dir,
        streams,
        curve,
        half_ps,
        remote_range_ps,
        (i64::MIN, i64::MAX),
        &mut pairs,
    );
    for (s, e) in pairs {
        f(s, e);
    }
}

/// A least-squares polynomial (degree 1 or 2) of residuals against B time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct LineFit {
    /// Points used.
    pub n: usize,
    /// Mean B time of the points, in ps.
    pub mean_s_ps: f64,
    /// Fitted residual at `mean_s_ps`, in ps.
    pub intercept_ps: f64,
    /// Fitted slope of the residual at `mean_s_ps`.
    pub slope: f64,
    /// Fitted curvature (`e = c0 + c1 u + curv u^2`, u from `mean_s_ps`), in 1/ps; 0 for a
    /// straight line.
    pub curv: f64,
    /// RMS of the points about the fit, in ps.
    pub rms_ps: f64,
    /// For a straight line, a bound on the curvature it left out (the rejected parabola's
    /// `|curv|` plus `CURVATURE_SIGNIFICANCE` standard errors), in 1/ps; else 0.
    pub curv_bound: f64,
    /// Covariance of `(c0, c1 * scale, curv * scale^2)`, scaled by `rms^2`.
    cov: [[f64; 3]; 3],
    /// Time scale of the normalised abscissa, in ps.
    scale_ps: f64,
}

impl LineFit {
    fn basis(&self, s_ps: f64) -> [f64; 3] {
        let x = (s_ps - self.mean_s_ps) / self.scale_ps;
        [1.0, x, x * x]
    }

    fn quad_form(&self, v: [f64; 3]) -> f64 {
        let mut q = 0.0;
        for (i, vi) in v.iter().enumerate() {
            for (j, vj) in v.iter().enumerate() {
                q += vi * self.cov[i][j] * vj;
            }
        }
        q.max(0.0)
    }

    /// Standard error of the fitted residual at B time `s_ps`, in ps.
    pub fn value_sigma(&self, s_ps: f64) -> f64 {
        self.quad_form(self.basis(s_ps)).sqrt()
    }

    /// Standard error of the fitted slope at B time `s_ps`.
    pub fn slope_sigma(&self, s_ps: f64) -> f64 {
        let [_, x, _] = self.basis(s_ps);
        (self.quad_form([0.0, 1.0, 2.0 * x])).sqrt() / self.scale_ps
    }

    /// The fit's residual at B time `s_ps`, in ps.
    pub fn value(&self, s_ps: f64) -> f64 {
        let u = s_ps - self.mean_s_ps;
        self.intercept_ps + u * (self.slope + self.curv * u)
    }
}

/// A curvature is kept only when it stands this many standard errors from zero; otherwise a
/// straight line is fitted, whose position error is smaller (by 1.5 at the centre of a
/// uniform span).
pub(crate) const CURVATURE_SIGNIFICANCE: f64 = 4.0;

/// Inverts a symmetric positive-definite matrix of size `d` (2 or 3) in the top-left of `m`.
fn invert(m: &[[f64; 3]; 3], d: usize) -> Option<[[f64; 3]; 3]> {
    let mut out = [[0.0; 3]; 3];
    if d == 2 {
        let det = m[0][0] * m[1][1] - m[0][1] * m[1][0];
        if det.abs() < 1e-300 || !det.is_finite() {
            return None;
        }
        out[0][0] = m[1][1] / det;
        out[1][1] = m[0][0] / det;
        out[0][1] = -m[0][1] / det;
        out[1][0] = out[0][1];
        return Some(out);
    }
    let c = |i: usize, j: usize| {
        let (r0, r1) = ((i + 1) % 3, (i + 2) % 3);
        let (c0, c1) = ((j + 1) % 3, (j + 2) % 3);
        m[r0][c0] * m[r1][c1] - m[r0][c1] * m[r1][c0]
    };
    let det = m[0][0] * c(0, 0) + m[0][1] * c(0, 1) + m[0][2] * c(0, 2);
    if det.abs() < 1e-300 || !det.is_finite() {
        return None;
    }
    for (i, row) in out.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = c(j, i) / det;
        }
    }
    Some(out)
}

/// Coefficients, unscaled covariance, weighted mean square residual and point count.
type LsqSolution = ([f64; 3], [[f64; 3]; 3], f64, usize);

/// Weighted least squares of `(s, e, w)` points on `[1, x, x^2][..d]`, `x = (s - mean)/scale`.
/// Returns the coefficients, the unscaled covariance, the weighted mean square residual and
/// the weight sum.
fn poly_lsq(
    points: impl Iterator<Item = (f64, f64, f64)> + Clone,
    mean: f64,
    scale: f64,
    d: usize,
) -> Option<LsqSolution> {
    let mut m = [[0.0; 3]; 3];
    let mut rhs = [0.0; 3];
    let mut n = 0usize;
    for (s, e, w) in points.clone() {
        let x = (s - mean) / scale;
        let v = [1.0, x, x * x];
        for i in 0..d {
            rhs[i] += w * v[i] * e;
            for j in 0..d {
                m[i][j] += w * v[i] * v[j];
            }
        }
        n += 1;
    }
    if n <= d {
        return None;
    }
    let inv = invert(&m, d)?;
    let mut b = [0.0; 3];
    for i in 0..d {
        for j in 0..d {
            b[i] += inv[i][j] * rhs[j];
        }
    }
    let mut sr2 = 0.0;
    for (s, e, w) in points {
        let x = (s - mean) / scale;
        let r = e - (b[0] + x * (b[1] + x * b[2]));
        sr2 += w * r * r;
    }
    Some((b, inv, sr2 / (n - d) as f64, n))
}

/// Least-squares line (or parabola, when `curvature` allows and it is significant) through
/// `(s, e)` points with `|e - fit| <= band`, trimmed iteratively: the band shrinks to
/// `band_sigmas` times the RMS, but never below `min_band_ps`. Returns `None` when fewer than
/// 3 points remain.
pub(crate) fn trimmed_fit(
    points: &[(i64, f64)],
    start_band_ps: f64,
    band_sigmas: f64,
    min_band_ps: f64,
    iterations: usize,
    curvature: bool,
) -> Option<LineFit> {
    let s0 = points.first()?.0;
    let mut band = start_band_ps;
    let mut fit: Option<LineFit> = None;
    for _ in 0..iterations {
        let keep = |&&(s, e): &&(i64, f64)| {
            let u = (s - s0) as f64;
            let centre = fit.map_or(0.0, |f| f.value(u));
            (e - centre).abs() <= band
        };
        let (mut n, mut su, mut smin, mut smax) = (0usize, 0.0, f64::INFINITY, f64::NEG_INFINITY);
        for &(s, _) in points.iter().filter(keep) {
            let u = (s - s0) as f64;
            n += 1;
            su += u;
            smin = smin.min(u);
            smax = smax.max(u);
        }
        if n < 3 {
            return fit.map(|f| LineFit {
                mean_s_ps: f.mean_s_ps + s0 as f64,
                ..f
            });
        }
        let mean = su / n as f64;
        let scale = ((smax - smin) / 2.0).max(1.0);
        let kept = points
            .iter()
            .filter(keep)
            .map(|&(s, e)| ((s - s0) as f64, e, 1.0));
        let solve = |d: usize| poly_lsq(kept.clone(), mean, scale, d);
        let mut sol = if curvature { solve(3) } else { None };
        let mut curv_bound = 0.0;
        if let Some((b, inv, ms, _)) = sol {
            // Keep the curvature only when it is significant.
            let sigma = (inv[2][2] * ms).sqrt();
            if b[2].abs() < CURVATURE_SIGNIFICANCE * sigma {
                sol = None;
                curv_bound = (b[2].abs() + CURVATURE_SIGNIFICANCE * sigma) / (scale * scale);
            }
        }
        let Some((b, inv, ms, n)) = sol.or_else(|| solve(2)) else {
            return fit.map(|f| LineFit {
                mean_s_ps: f.mean_s_ps + s0 as f64,
                ..f
            });
        };
        let mut cov = inv;
        cov.iter_mut().flatten().for_each(|c| *c *= ms);
        let rms = ms.sqrt();
        fit = Some(LineFit {
            n,
            mean_s_ps: mean,
            intercept_ps: b[0],
            slope: b[1] / scale,
            curv: b[2] / (scale * scale),
            rms_ps: rms,
            curv_bound,
            cov,
            scale_ps: scale,
        });
        band = (band_sigmas * rms).max(min_band_ps);
    }
    fit.map(|f| LineFit {
        mean_s_ps: f.mean_s_ps + s0 as f64,
        ..f
    })
}

/// A weighted polynomial through `(s_ps, value, sigma)` points, degree 2 when `curvature`
/// allows and the curvature is significant, else 1. The tracking loop's predictor.
pub(crate) fn weighted_fit(points: &[(i64, f64, f64)], curvature: bool) -> Option<LineFit> {
    let s0 = points.first()?.0;
    let (mut sw, mut su, mut smin, mut smax) = (0.0, 0.0, f64::INFINITY, f64::NEG_INFINITY);
    for &(s, _, sig) in points {
        let u = (s - s0) as f64;
        let w = 1.0 / (sig * sig).max(1e-12);
        sw += w;
        su += w * u;
        smin = smin.min(u);
        smax = smax.max(u);
    }
    let mean = su / sw;
    let scale = ((smax - smin) / 2.0).max(1.0);
    let pts = points.iter().map(|&(s, v, sig)| {
        let u = (s - s0) as f64;
        (u, v, 1.0 / (sig * sig).max(1e-12))
    });
    let mut sol = if curvature && points.len() >= 4 {
        poly_lsq(pts.clone(), mean, scale, 3)
    } else {
        None
    };
    let mut curv_bound = 0.0;
    if let Some((b, inv, _, _)) = sol {
        // Weights are inverse variances, so the covariance needs no residual scale.
        let sigma = inv[2][2].sqrt();
        if b[2].abs() < CURVATURE_SIGNIFICANCE * sigma {
            sol = None;
            curv_bound = (b[2].abs() + CURVATURE_SIGNIFICANCE * sigma) / (scale * scale);
        }
    }
    let (b, inv, _, n) = sol.or_else(|| poly_lsq(pts, mean, scale, 2))?;
    Some(LineFit {
        n,
        mean_s_ps: mean + s0 as f64,
        intercept_ps: b[0],
        slope: b[1] / scale,
        curv: b[2] / (scale * scale),
        rms_ps: 1.0,
        curv_bound,
        cov: inv,
        scale_ps: scale,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    #[test]
    fn integer_floor_and_ceil_match_libm() {
        for x in [
            -2.5,
            -2.0,
            -1e-9,
            0.0,
            1e-9,
            0.5,
            1.0,
            7.999,
            1e15 + 0.5,
            -1e15 - 0.5,
            // Around the limit of the rounding trick, and beyond it.
            ROUND_SMALL_LIMIT - 0.5,
            ROUND_SMALL_LIMIT,
            -ROUND_SMALL_LIMIT + 0.25,
            3e15 + 0.5,
            -3e15 - 0.5,
            4.5e18,
            -4.5e18,
            // Ties of the rounding, and signed zero.
            0.5,
            1.5,
            2.5,
            -0.5,
            -1.5,
            -0.0,
        ] {
            assert_eq!(floor_i64(x), x.floor() as i64, "{x}");
            assert_eq!(ceil_i64(x), x.ceil() as i64, "{x}");
        }
        let mut rng = StdRng::seed_from_u64(5);
        for _ in 0..100_000 {
            let x = match rng.random_range(0..3) {
                0 => rng.random_range(-1e15..1e15),
                1 => rng.random_range(-1e6..1e6f64).round() + 0.5 * rng.random_range(-1..=1) as f64,
                _ => rng.random_range(-1e12..1e12f64).round(),
            };
            assert_eq!(floor_i64(x), x.floor() as i64, "{x}");
            assert_eq!(ceil_i64(x), x.ceil() as i64, "{x}");
        }
    }

    /// The scan as it was before the blocked search: one [`advance`] from the previous
    /// position and a branchy loop per remote tag. [`scan_into`] must give exactly this.
    fn scan_reference(
        dir: Direction,
        (remote, local): (&[u64], &[u64]),
        curve: &Curve,
        half_ps: f64,
        (remote_lo_ps, remote_hi_ps): (i64, i64),
        (s_lo, s_hi): (i64, i64),
    ) -> Vec<(i64, f64)> {
        let lo_r = remote_lo_ps.max(0) as u64;
        let hi_r = remote_hi_ps.max(0) as u64;
        let first = remote.partition_point(|&t| t < lo_r);
        let last = first + remote[first..].partition_point(|&t| t < hi_r);
        let ref_ps = curve.line.ref_time_ps;
        let (off, drift, curv) = (curve.line.offset_ps, curve.line.drift, curve.curv);
        let mut out = Vec::new();
        let mut k = 0usize;
        for &r in &remote[first..last] {
            let (lo_t, hi_t) = match dir {
                Direction::AB => {
                    let u = (r as i64 - ref_ps) as f64;
                    let t = off + u * (drift + curv * u);
                    (
                        r as i64 - (t + half_ps).floor() as i64,
                        r as i64 - (t - half_ps).ceil() as i64,
                    )
                }
                Direction::BA => {
                    let v = (r as i64 - ref_ps) as f64 - off;
                    let u0 = v * (1.0 / (1.0 + drift));
                    let slope = 1.0 + drift + 2.0 * curv * u0;
                    let u = u0 - curv * u0 * u0 / slope;
                    let h = half_ps / slope.abs();
                    (
                        ref_ps + (u - h).ceil() as i64,
                        ref_ps + (u + h).floor() as i64,
                    )
                }
            };
            k = advance(local, k, lo_t.max(0) as u64);
            let mut j = k;
            while j < local.len() && (local[j] as i64) <= hi_t {
                let l = local[j] as i64;
                let (s, e) = match dir {
                    Direction::AB => {
                        let u = (r as i64 - ref_ps) as f64;
                        (
                            r as i64,
                            (r as i64 - l) as f64 - (off + u * (drift + curv * u)),
                        )
                    }
                    Direction::BA => {
                        let ul = (l - ref_ps) as f64;
                        (l, (r as i64 - l) as f64 - (off + ul * (drift + curv * ul)))
                    }
                };
                if s >= s_lo && s < s_hi {
                    out.push((s, e));
                }
                j += 1;
            }
        }
        out
    }

    /// Windows that turn back (the AB peak's drift passes 1, so its window, having moved
    /// forward, moves back) give the tag-by-tag result, which never moved back either.
    #[test]
    fn windows_that_turn_back_start_from_the_furthest_start() {
        let mut rng = StdRng::seed_from_u64(12);
        let local = stream(&mut rng, 20_000, 1_000_000, 5_000);
        let remote = stream(&mut rng, 4_000, 1_000_000, 20_000);
        // T' = 2 curv u reaches 1 at u = 2e7 ps, a quarter of the way through the streams.
        let curve = Curve {
            line: PeakLine {
                ref_time_ps: 1_000_000,
                offset_ps: 0.0,
                drift: 0.0,
            },
            curv: 2.5e-8,
        };
        for half_ps in [3_000.0, 20_000.0, 100_000.0] {
            let want = scan_reference(
                Direction::AB,
                (&remote, &local),
                &curve,
                half_ps,
                (0, i64::MAX),
                (i64::MIN, i64::MAX),
            );
            let mut got: Vec<(i64, f64)> = Vec::new();
            scan_into(
                Direction::AB,
                (&remote, &local),
                &curve,
                half_ps,
                (0, i64::MAX),
                (i64::MIN, i64::MAX),
                &mut got,
            );
            assert!(want.len() > 100, "{} pairs", want.len());
            assert_eq!(got, want, "half {half_ps}");
        }
    }

    /// Windows given per remote tag by a table, in any order: `(remote tag, lo, hi)`, sorted
    /// by tag, one entry per distinct tag.
    #[derive(Clone, Copy)]
    struct TableGeometry<'a>(&'a [(u64, i64, i64)]);

    impl Geometry for TableGeometry<'_> {
        fn window(self, r: u64) -> (i64, i64, f64) {
            let (_, lo, hi) = self.0[self.0.partition_point(|w| w.0 < r)];
            (lo, hi, r as f64)
        }

        fn pair(self, r: u64, pred: f64, l: u64) -> (i64, f64) {
            (l as i64, pred - l as f64 + r as f64)
        }
    }

    /// The kernel on arbitrary windows, which need not move forward: every search span gives
    /// the tag-by-tag result (`advance` from the previous position, which never moves back).
    #[test]
    fn kernel_matches_tag_by_tag_on_arbitrary_windows() {
        let mut rng = StdRng::seed_from_u64(13);
        for case in 0..300 {
            let (n_local, n_remote) = (rng.random_range(0..3_000), rng.random_range(0..600));
            let local = stream(&mut rng, n_local, 0, 50);
            let mut remote = stream(&mut rng, n_remote, 0, 200);
            remote.dedup();
            let end = local.last().copied().unwrap_or(0) as i64;
            let table: Vec<(u64, i64, i64)> = remote
                .iter()
                .map(|&r| {
                    // Mostly forward-moving narrow windows, some jumping anywhere, some wide.
                    let lo = match rng.random_range(0..4) {
                        0 => rng.random_range(-100..end + 100),
                        _ => r as i64 / 4 + rng.random_range(-300..300),
                    };
                    let width = [0, 5, 40, 400][rng.random_range(0..4)];
                    (r, lo, lo + rng.random_range(-3..=width))
                })
                .collect();
            let geo = TableGeometry(&table);
            let s_range = [(i64::MIN, i64::MAX), (end / 3, 2 * end / 3)][case % 2];
            let mut want = Vec::new();
            let mut k = 0;
            for &(r, lo, hi) in &table {
                k = advance(&local, k, lo.max(0) as u64);
                let win = Window {
                    lo_ps: 0,
                    hi_ps: hi,
                    pred_ps: r as f64,
                };
                emit_all(geo, r, &win, &local, k, s_range, &mut want);
            }
            let mut got: [Vec<(i64, f64)>; 4] = Default::default();
            scan_blocks::<_, _, 16>(&remote, &local, geo, s_range, &mut got[0]);
            scan_blocks::<_, _, 64>(&remote, &local, geo, s_range, &mut got[1]);
            scan_blocks::<_, _, 512>(&remote, &local, geo, s_range, &mut got[2]);
            scan_dispatch(&remote, &local, geo, s_range, &mut got[3]);
            for g in &got {
                assert_eq!(g, &want, "case {case}");
            }
        }
    }

    /// Sorted Poisson-like tags: `n` gaps drawn in `1..=2 * mean_gap`, from `start`, with some
    /// runs of equal tags.
    fn stream(rng: &mut StdRng, n: usize, start: u64, mean_gap: u64) -> Vec<u64> {
        let mut t = start;
        (0..n)
            .map(|_| {
                if rng.random_range(0..50) != 0 {
                    t += rng.random_range(1..=2 * mean_gap);
                }
                t
            })
            .collect()
    }

    /// The blocked, branch-free scan gives exactly the pairs, in exactly the order, of the
    /// tag-by-tag one: across local densities from below one to hundreds of tags per remote
    /// tag (every search span and its fallback), windows holding from no tag to dozens (the
    /// re-emitted blocks), windows that move back (a drift above 1, which the running start
    /// handles), both directions, and cuts of the remote and B-time ranges.
    #[test]
    fn blocked_scan_matches_tag_by_tag_reference() {
        let mut rng = StdRng::seed_from_u64(11);
        let mut total = 0usize;
        for case in 0..400 {
            let local_gap = 1_000 * rng.random_range(1..100u64);
            let per_remote = [0.3, 1.0, 2.8, 14.0, 60.0, 400.0][case % 6];
            let remote_gap = ((local_gap as f64 * per_remote) as u64).max(1);
            let n_local = rng.random_range(0..5_000);
            let n_remote = rng.random_range(0..(200_000_000 / remote_gap).clamp(1, 3_000) as usize);
            let offset = rng.random_range(-50_000i64..50_000);
            let start = 10_000_000u64;
            let local = stream(&mut rng, n_local, start, local_gap / 2 + 1);
            let remote_start = (start as i64 + offset.max(0)) as u64;
            let remote = stream(&mut rng, n_remote, remote_start, remote_gap / 2 + 1);
            // Some remote tags exactly on a local one shifted by the offset: exact pairs.
            let mut remote = remote;
            for &l in local.iter().step_by(7) {
                remote.push((l as i64 + offset).max(0) as u64);
            }
            remote.sort_unstable();
            let half_ps = [
                0.0,
                5.0,
                300.0,
                0.3 * local_gap as f64,
                4.0 * local_gap as f64,
            ][rng.random_range(0..5)];
            let drift = [0.0, 1e-5, -3e-6, 2.0][rng.random_range(0..4)];
            let curv = [0.0, 1e-15, -2e-14][rng.random_range(0..3)];
            let curve = Curve {
                line: PeakLine {
                    ref_time_ps: start as i64 + rng.random_range(0..100_000_000),
                    offset_ps: offset as f64 + rng.random_range(-0.5..0.5),
                    drift,
                },
                curv,
            };
            let span = remote.last().copied().unwrap_or(0) as i64;
            let remote_range = if rng.random_range(0..2) == 0 {
                (0, i64::MAX)
            } else {
                (
                    rng.random_range(0..span.max(1)),
                    rng.random_range(0..span.max(1) * 2),
                )
            };
            let s_range = if rng.random_range(0..2) == 0 {
                (i64::MIN, i64::MAX)
            } else {
                (
                    rng.random_range(0..span.max(1)),
                    rng.random_range(0..span.max(1) * 2),
                )
            };
            for dir in [Direction::AB, Direction::BA] {
                let want = scan_reference(
                    dir,
                    (&remote, &local),
                    &curve,
                    half_ps,
                    remote_range,
                    s_range,
                );
                let mut got: Vec<(i64, f64)> = vec![(1, 2.0)];
                scan_into(
                    dir,
                    (&remote, &local),
                    &curve,
                    half_ps,
                    remote_range,
                    s_range,
                    &mut got,
                );
                assert_eq!(got[0], (1, 2.0), "appends");
                let same = got.len() == want.len() + 1
                    && got[1..]
                        .iter()
                        .zip(&want)
                        .all(|(g, w)| g.0 == w.0 && g.1.to_bits() == w.1.to_bits());
                assert!(
                    same,
                    "case {case} {dir:?}: {} pairs, want {}",
                    got.len() - 1,
                    want.len()
                );
                let mut residuals: Vec<f64> = Vec::new();
                scan_into(
                    dir,
                    (&remote, &local),
                    &curve,
                    half_ps,
                    remote_range,
                    s_range,
                    &mut residuals,
                );
                assert!(residuals
                    .iter()
                    .zip(&want)
                    .all(|(g, w)| g.to_bits() == w.1.to_bits()));
                assert_eq!(residuals.len(), want.len());
                total += want.len();
            }
        }
        assert!(total > 100_000, "{total} pairs in all");
    }

    #[test]
    fn advance_finds_lower_bound() {
        // Repeated values and uneven gaps, so that every branch of the search is taken.
        let tags: Vec<u64> = (0..1000u64).map(|i| (i * 10 + i % 7) / 3).collect();
        let mut tags2 = tags.clone();
        tags2.extend([tags[999]; 40]);
        for tags in [&tags, &tags2] {
            for target in 0..tags[tags.len() - 1] + 20 {
                let want = tags.partition_point(|&t| t < target);
                for start in [
                    0usize,
                    want.saturating_sub(1),
                    want.saturating_sub(17),
                    want,
                ] {
                    assert_eq!(advance(tags, start, target), want, "target {target}");
                }
            }
        }
    }

    #[test]
    fn scan_recovers_exact_pairs_both_directions() {
        // Remote tags at s, locals offset by a drifting T (BA) or -T (AB).
        let line = PeakLine {
            ref_time_ps: 1_000_000,
            offset_ps: 5_000.25,
            drift: 1e-5,
        };
        let b: Vec<u64> = (0..100).map(|i| 1_000_000 + i * 100_000).collect();
        let a_for_ab: Vec<u64> = b
            .iter()
            .map(|&s| (s as f64 - line.at(s as i64)).round() as u64)
            .collect();
        let mut n = 0;
        scan(
            Direction::AB,
            (&b, &a_for_ab),
            &Curve::straight(line),
            1.0,
            (0, i64::MAX),
            |_, e| {
                assert!(e.abs() <= 0.5 + 1e-9);
                n += 1;
            },
        );
        assert_eq!(n, 100);
        let a_remote: Vec<u64> = b
            .iter()
            .map(|&s| (s as f64 + line.at(s as i64)).round() as u64)
            .collect();
        let mut seen = Vec::new();
        scan(
            Direction::BA,
            (&a_remote, &b),
            &Curve::straight(line),
            1.0,
            (0, i64::MAX),
            |s, e| {
                assert!(e.abs() <= 0.5 + 1e-6, "e = {e}");
                seen.push(s as u64);
            },
        );
        assert_eq!(seen, b);
    }
}
