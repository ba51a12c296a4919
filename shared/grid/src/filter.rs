//! The Markov filter: odometry accumulation, when to move the volume, the sensor update and
//! the pose, over any [`VolumeBackend`].

use crate::GridError;
use crate::extract::{self, ExtractParams, PoseEstimate};
use crate::floors::{CellRect, Floors};
use crate::geometry::{GridGeometry, Pose2, wrap_angle};
use crate::odometry::{KernelLimits, MotionAccumulator, MotionNoise, MotionStep, OdometryDelta};
use crate::sensor::{self, ConfidenceParams, PlaneView, ResampleStats};

/// Where the belief volume lives and how its passes run. All values are the belief up to a
/// positive factor; backends normalise when they see fit.
pub trait VolumeBackend: Send {
    /// Short name for logs and errors (`"cpu"`, `"wgpu"`).
    fn name(&self) -> &'static str;
    /// The geometry the volume was allocated for.
    fn geometry(&self) -> &GridGeometry;
    /// Replaces the belief with `values` (`[Θ × Y × X]`, any positive total).
    fn load(&mut self, values: &[f32]) -> Result<(), GridError>;
    /// Applies one motion step (shift + blur, circular in θ).
    fn motion(&mut self, step: &MotionStep) -> Result<(), GridError>;
    /// Mixes `uniform_weight` of a uniform belief into the belief (the chance that the
    /// vehicle is anywhere: recovery from a kidnapping) — the belief as held, normalised at
    /// the last load or correction less any mass that has left the map since — then multiplies every θ
    /// plane by the floored `X × Y` likelihood and renormalises, in one pass: per cell
    /// `v · l · scale · (1 − w) + (w / N) · l`. Returns the mass the product had, relative
    /// to the (mixed) belief before it.
    fn correct(&mut self, likelihood_xy: &[f32], uniform_weight: f32) -> Result<f64, GridError> {
        let n = self.geometry().len() as f32;
        self.correct_mixed(likelihood_xy, &Mix::uniform(uniform_weight, n))
    }
    /// [`Self::correct`] with any [`Mix`]: per cell `v · l · scale · keep + (uniform +
    /// from_plane · max(l − plane_floor, 0)) · l` — recovery's mass drawn from the plane
    /// where it rises above its floor, as well as uniformly.
    fn correct_mixed(&mut self, likelihood_xy: &[f32], mix: &Mix) -> Result<f64, GridError>;
    /// Reads the pose off the belief: entropy, the top modes and a Gaussian fit around the
    /// dominant one (see [`crate::extract`]).
    fn extract(&mut self, params: &ExtractParams) -> Result<PoseEstimate, GridError>;
    /// The normalised volume (copied off the backend: for tests, viewers and checkpoints).
    fn read(&mut self) -> Result<Vec<f32>, GridError>;
    /// The normalised xy marginal, `X × Y`.
    fn xy_marginal(&mut self) -> Result<Vec<f32>, GridError>;

    /// Whether the filter should take a floor's motion, sensor update and pose one after
    /// the other, so the floor's volume is still in cache for the next pass, rather than
    /// each pass over every floor in turn. The same operations on the same values either
    /// way; the default (every pass over every floor) suits a backend that queues its
    /// passes.
    fn floor_by_floor(&self) -> bool {
        false
    }

    /// The belief's total as held, relative to its last normalisation: below 1 once
    /// motion has carried mass off the map. The ramps' transfer renormalises the floors
    /// it touches and must not forgive that loss there only. The default says 1 (a
    /// backend that cannot tell forgives it).
    fn held_mass(&mut self) -> Result<f64, GridError> {
        Ok(1.0)
    }

    /// Takes the belief out of `rect` (every channel): returns it, normalised as the
    /// belief was, `[Θ × h × w]`; the rest is renormalised (uniform if nothing is left).
    /// The ramps' transfer between floors. The default goes through [`Self::read`] and
    /// [`Self::load`], exact on any backend.
    fn take_region(&mut self, rect: &CellRect) -> Result<Vec<f32>, GridError> {
        let g = *self.geometry();
        let mut v = self.read()?;
        let mut out = Vec::with_capacity(rect.plane_len() * g.ntheta);
        for c in 0..g.ntheta {
            for iy in rect.iy0..rect.iy1 {
                let row = g.index(c, iy, 0);
                out.extend_from_slice(&v[row + rect.ix0..row + rect.ix1]);
                v[row + rect.ix0..row + rect.ix1].fill(0.0);
            }
        }
        let left: f64 = v.iter().map(|&x| f64::from(x)).sum();
        if left > 0.0 && left.is_finite() {
            self.load(&v)?;
        } else {
            self.load(&vec![1.0; g.len()])?;
        }
        Ok(out)
    }

    /// `belief ← keep · belief + values` in `rect` (`[Θ × h × w]`, as
    /// [`Self::take_region`] returns), then renormalised. Default through read / load.
    fn add_region(&mut self, rect: &CellRect, values: &[f32], keep: f32) -> Result<(), GridError> {
        let g = *self.geometry();
        if values.len() != rect.plane_len() * g.ntheta {
            return Err(GridError::BeliefSize {
                got: values.len(),
                want: rect.plane_len() * g.ntheta,
            });
        }
        let mut v = self.read()?;
        v.iter_mut().for_each(|x| *x *= keep);
        let mut k = 0;
        for c in 0..g.ntheta {
            for iy in rect.iy0..rect.iy1 {
                let row = g.index(c, iy, 0);
                for x in &mut v[row + rect.ix0..row + rect.ix1] {
                    *x += values[k];
                    k += 1;
                }
            }
        }
        self.load(&v)
    }
}

/// What a sensor update mixes into the belief before multiplying by the likelihood `l`:
/// per cell the belief × `keep`, plus `uniform + from_plane · max(l − plane_floor, 0)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mix {
    /// Share of the belief kept.
    pub keep: f32,
    /// Mass added to every cell.
    pub uniform: f32,
    /// Mass added per unit of likelihood above `plane_floor` (every θ alike).
    pub from_plane: f32,
    /// The likelihood's floor: where the plane says nothing, nothing is drawn from it.
    pub plane_floor: f32,
}

impl Mix {
    /// `w` of a uniform belief over `cells` cells, the rest kept.
    pub fn uniform(w: f32, cells: f32) -> Self {
        let w = w.clamp(0.0, 1.0);
        Self {
            keep: 1.0 - w,
            uniform: w / cells,
            from_plane: 0.0,
            plane_floor: 0.0,
        }
    }
}

/// Everything the filter needs besides its backend.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FilterParams {
    /// Where the belief volume sits in the `map` frame, and its size.
    pub geometry: GridGeometry,
    /// Odometry noise of the motion model (Thrun's α1..α4).
    pub noise: MotionNoise,
    /// Largest motion-blur kernels, in cells and channels.
    pub kernel: KernelLimits,
    /// Lower bound of the likelihood: keeps one heatmap failure from zeroing the true pose,
    /// and lets a kidnapped vehicle recover.
    pub sensor_floor: f32,
    /// The plane is raised to this power before the floor (in `(0, 1]`; 1: as it is).
    /// Below 1 a plane speaks over more of its cells, graded, where the floor alone keeps
    /// only its peak's top (a plane floored at 0.75 of its peak says nothing of a cell at
    /// half the peak): a peak a little off still pulls toward itself, and a second place
    /// the plane holds likely is not cut away. The floor still bounds one plane's evidence.
    pub sensor_exponent: f32,
    /// With one plane per floor: 0 floors each plane as it comes (a floor the floor head
    /// doubts keeps only the plane's cells that still rise above `sensor_floor`); above 0
    /// the planes' sum (where the vehicle is, whatever the floor) is floored once and
    /// every floor takes it, weighted by its plane's mass relative to the likeliest
    /// floor's but never below this: the floor head's evidence is bounded apart from the
    /// position's, since storeys look alike and one can be right while the other is not.
    pub floor_evidence: f32,
    /// Planes whose mass is spread over look-alike places are floored higher
    /// ([`ConfidenceParams`]; off: every plane at `sensor_floor`).
    pub confidence: ConfidenceParams,
    /// Thresholds and windows of the pose extraction.
    pub extract: ExtractParams,
    /// How much uniform mass is mixed in before each sensor update.
    pub recovery: RecoveryParams,
    /// The exact discrete motion: the rotation held back below one channel steers every
    /// channel's translation and turns the reported yaw, and the channels' sub-cell
    /// remainders shift with their mass ([`MotionAccumulator::exact`]). Off: each channel
    /// drives along its own heading and keeps its remainders, as the paper's T_t. Off by
    /// default: on the rig's validation drive more precise and less honest, on the
    /// one-storey car park's less precise (README).
    pub exact_turns: bool,
}

/// Recovery from a wrong belief (a kidnapping, a bad stretch): before each sensor update a
/// share of uniform mass is mixed in — always `base_weight` (the prior chance of being
/// anywhere, so the true pose is never quite zero), and up to `max_weight` more when the
/// observations stop agreeing with the belief. Agreement is the sensor update's normaliser
/// relative to what a uniform belief would get from the same plane; as AMCL does with
/// w_slow / w_fast, a fast running average falling below a slow one means the belief no
/// longer explains what the camera sees, and the injected share is
/// `max_weight · (1 − w_fast / w_slow)`.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(deny_unknown_fields, default)
)]
pub struct RecoveryParams {
    /// Uniform mass mixed in before every sensor update (the chance of being anywhere).
    pub base_weight: f64,
    /// Up to this much more when the observations stop agreeing with the belief.
    pub max_weight: f64,
    /// Smoothing of the slow agreement average, per update.
    pub alpha_slow: f64,
    /// Smoothing of the fast average (0 < `alpha_slow` < `alpha_fast` ≤ 1).
    pub alpha_fast: f64,
    /// Share of the `max_weight` part drawn from the current plane (where it rises above
    /// the sensor floor, every heading alike) instead of uniformly: a kidnapped vehicle's
    /// true place gets mass at once, not only what the uniform share leaves it.
    pub from_plane: f64,
    /// While the planes' running support of the belief ([`ExtractParams::ok_support`]'s
    /// average) is below this (0: never), mass is drawn from the plane where it rises
    /// above its floor: the planes' peaks have lain away from the belief for a while.
    pub unsupported_below: f64,
    /// The most mass drawn so (at support 0; in proportion up to `unsupported_below`).
    pub unsupported_weight: f64,
    /// A second, global belief that proposes where the vehicle is when the tracked one
    /// stops explaining what the camera sees.
    pub relocaliser: RelocaliserParams,
}

/// A second belief beside the tracked one, always global: a low likelihood floor and a
/// steady uniform share let it find the vehicle within a few frames from anywhere, which
/// the tracked belief (whose high floor keeps false peaks from dragging it away) cannot.
/// Both beliefs predict every plane; the log of each one's predictive likelihood (both
/// with the tracked belief's floored planes, or with `score_floor`'s) feeds a CUSUM test
/// of "the second explains the planes better"; past `switch_nats`, if the second is sure
/// (`ok`) of a pose away from the tracked one (another mode or another floor), the
/// tracked belief becomes a copy of it. While the tracked belief is right both agree and
/// nothing changes.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(deny_unknown_fields, default)
)]
pub struct RelocaliserParams {
    /// The second belief's likelihood floor, in `(0, 1]`; 0 turns it off (no second
    /// belief, no second set of volumes).
    pub sensor_floor: f64,
    /// Uniform mass mixed into it before every sensor update, in `[0, 0.5]`.
    pub base_weight: f64,
    /// How much better (in nats, summed over the frames since it last was not) the second
    /// belief must have predicted the planes before it may replace the tracked one.
    pub switch_nats: f64,
    /// Whether the second belief may replace the tracked one at all; without, it only
    /// casts doubt (`doubt_nats`).
    pub hand_over: bool,
    /// While the CUSUM is at least this (nats), an `ok` pose is reported `ambiguous`: a
    /// competing hypothesis explains the camera better. 0: never.
    pub doubt_nats: f64,
    /// The CUSUM's allowance per plane (nats): the second belief follows every plane
    /// closely, so it predicts the next one somewhat better even while the tracked belief
    /// is right; only a lead beyond this counts.
    pub drift_nats: f64,
    /// The share of its `base_weight` drawn from the planes where they rise above its
    /// floor (every θ alike) instead of uniformly, in `[0, 1]`: as Mixture MCL draws some
    /// samples from the sensor, the second belief then gathers where the camera says the
    /// vehicle is within a few planes, not only where its uniform share lets it. Its
    /// score stays a prediction: a plane's share enters before the next plane is scored.
    pub from_plane: f64,
    /// The floor the two predictions are scored with, in `[0, 1]`; 0: the tracked
    /// belief's own floored planes. The update's high floor bounds what one plane can say
    /// (a kidnapped belief and the second one differ by at most ln 4/3 per plane at 0.75);
    /// scored against the plane floored only this low, a plane that puts the vehicle
    /// elsewhere than the tracked belief says so by several nats, which the CUSUM then
    /// weighs. With `floor_evidence` the floor head's weights are floored at this value
    /// too (its own bound lifted); a plane floor raised by `sensor.confidence` is not
    /// applied to the score.
    pub score_floor: f64,
}

impl Default for RelocaliserParams {
    fn default() -> Self {
        Self::OFF
    }
}

impl RelocaliserParams {
    /// No second belief.
    pub const OFF: Self = Self {
        sensor_floor: 0.0,
        base_weight: 0.01,
        switch_nats: 4.0,
        hand_over: true,
        doubt_nats: 0.0,
        drift_nats: 0.0,
        from_plane: 0.0,
        score_floor: 0.0,
    };

    /// Whether a second belief runs.
    pub fn is_on(&self) -> bool {
        self.sensor_floor > 0.0
    }

    /// Checks `sensor_floor` in `[0, 1]`, `base_weight` in `[0, 0.5]`, a finite
    /// `switch_nats` > 0, finite `doubt_nats`, `drift_nats` ≥ 0, `from_plane` and
    /// `score_floor` in `[0, 1]`.
    pub fn validate(&self) -> Result<(), GridError> {
        let ok = (0.0..=1.0).contains(&self.sensor_floor)
            && (0.0..=1.0).contains(&self.from_plane)
            && (0.0..=1.0).contains(&self.score_floor)
            && (0.0..=0.5).contains(&self.base_weight)
            && self.switch_nats.is_finite()
            && self.switch_nats > 0.0
            && self.doubt_nats.is_finite()
            && self.doubt_nats >= 0.0
            && self.drift_nats.is_finite()
            && self.drift_nats >= 0.0;
        if ok {
            Ok(())
        } else {
            Err(GridError::Recovery(format!(
                "relocaliser: need sensor_floor in [0, 1], base_weight in [0, 0.5], switch_nats > 0, doubt_nats ≥ 0, drift_nats ≥ 0, from_plane and score_floor in [0, 1], got {self:?}"
            )))
        }
    }
}

impl Default for RecoveryParams {
    fn default() -> Self {
        // Tuned on the validation drive (README; config/default.toml).
        Self {
            base_weight: 1e-4,
            max_weight: 0.02,
            alpha_slow: 0.01,
            alpha_fast: 0.2,
            from_plane: 0.0,
            unsupported_below: 0.0,
            unsupported_weight: 0.05,
            relocaliser: RelocaliserParams::OFF,
        }
    }
}

impl RecoveryParams {
    /// No uniform mass ever: the plain Markov filter (a belief that is wrong stays wrong
    /// as long as the floor allows).
    pub const OFF: Self = Self {
        base_weight: 0.0,
        max_weight: 0.0,
        alpha_slow: 0.01,
        alpha_fast: 0.2,
        from_plane: 0.0,
        unsupported_below: 0.0,
        unsupported_weight: 0.0,
        relocaliser: RelocaliserParams::OFF,
    };

    /// Checks that the weights are in `[0, 0.5]`, `0 < alpha_slow < alpha_fast ≤ 1`,
    /// `from_plane` and `unsupported_below` in `[0, 1]`.
    pub fn validate(&self) -> Result<(), GridError> {
        let ok = (0.0..=0.5).contains(&self.base_weight)
            && (0.0..=0.5).contains(&self.max_weight)
            && (0.0..=0.5).contains(&self.unsupported_weight)
            && self.alpha_slow > 0.0
            && self.alpha_slow < self.alpha_fast
            && self.alpha_fast <= 1.0
            && (0.0..=1.0).contains(&self.from_plane)
            && (0.0..=1.0).contains(&self.unsupported_below);
        if ok {
            self.relocaliser.validate()
        } else {
            Err(GridError::Recovery(format!(
                "need base_weight, max_weight and unsupported_weight in [0, 0.5], 0 < alpha_slow < alpha_fast ≤ 1, from_plane and unsupported_below in [0, 1], got {self:?}"
            )))
        }
    }
}

impl FilterParams {
    /// How many volumes a filter over `floors` floors takes: one per floor, twice that
    /// with the relocaliser's second belief.
    pub fn volumes_for(&self, floors: usize) -> usize {
        if self.recovery.relocaliser.is_on() {
            2 * floors
        } else {
            floors
        }
    }

    /// The relocaliser's own filter: its floor and uniform share, no adaptive part.
    fn relocaliser(&self) -> Self {
        let r = self.recovery.relocaliser;
        Self {
            sensor_floor: r.sensor_floor as f32,
            recovery: RecoveryParams {
                base_weight: r.base_weight,
                max_weight: 0.0,
                from_plane: 0.0,
                unsupported_below: 0.0,
                relocaliser: RelocaliserParams::OFF,
                ..self.recovery
            },
            // Its pose is only proposed, never reported: no evidence of its own, and so no
            // threshold on it either.
            extract: ExtractParams {
                evidence_floor: 0.0,
                ok_evidence_nats: None,
                ..self.extract
            },
            ..*self
        }
    }

    /// Checks the parts a filter cannot run with wrong: geometry, noise, kernel sizes,
    /// recovery, `sensor_floor` in `(0, 1]`, `floor_evidence` in `[0, 1]`, and the
    /// extraction radii, `top_k`, the status thresholds in `[0, 1]` and the covariance
    /// scales finite and > 0.
    pub fn validate(&self) -> Result<(), GridError> {
        self.geometry.validate()?;
        self.noise.validate()?;
        self.kernel.validate(&self.geometry)?;
        self.recovery.validate()?;
        self.confidence.validate()?;
        if !(self.sensor_floor > 0.0 && self.sensor_floor <= 1.0) {
            return Err(GridError::Floor(self.sensor_floor));
        }
        if !(self.sensor_exponent > 0.0 && self.sensor_exponent <= 1.0) {
            return Err(GridError::Plane(format!(
                "sensor exponent must be in (0, 1], got {}",
                self.sensor_exponent
            )));
        }
        if !(0.0..=1.0).contains(&self.floor_evidence) {
            return Err(GridError::Floors(format!(
                "floor_evidence must be in [0, 1], got {}",
                self.floor_evidence
            )));
        }
        let e = &self.extract;
        if !(e.fit_radius_m > 0.0 && e.mode_separation_m > 0.0 && e.top_k >= 1) {
            return Err(GridError::Extract(
                "fit_radius_m and mode_separation_m must be > 0 and top_k ≥ 1".into(),
            ));
        }
        let thresholds = [
            e.lost_mass,
            e.ambiguous_ratio,
            e.ok_mass,
            e.ok_floor_probability,
        ];
        if !thresholds.iter().all(|v| (0.0..=1.0).contains(v)) {
            return Err(GridError::Extract(
                "lost_mass, ambiguous_ratio, ok_mass and ok_floor_probability must be in [0, 1]"
                    .into(),
            ));
        }
        let evidence_ok = (0.0..=1.0).contains(&e.evidence_floor)
            && e.evidence_alpha > 0.0
            && e.evidence_alpha <= 1.0
            && e.ok_evidence_nats.is_none_or(f64::is_finite)
            && (e.ok_evidence_nats.is_none() || e.evidence_floor > 0.0);
        if !evidence_ok {
            return Err(GridError::Extract(format!(
                "evidence_floor must be in [0, 1], evidence_alpha in (0, 1] and ok_evidence_nats finite and only with evidence_floor > 0, got {}, {}, {:?}",
                e.evidence_floor, e.evidence_alpha, e.ok_evidence_nats
            )));
        }
        let scales = [
            e.covariance_scale,
            e.heading_covariance_scale.unwrap_or(1.0),
        ];
        if !scales.iter().all(|s| s.is_finite() && *s > 0.0) {
            return Err(GridError::Extract(
                "covariance_scale and heading_covariance_scale must be finite and > 0".into(),
            ));
        }
        Ok(())
    }
}

/// What one sensor update did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CorrectReport {
    /// What resampling the plane onto the grid found (invalid values, cells outside).
    pub resample: ResampleStats,
    /// Σ belief · likelihood: how well the plane agreed with the prediction.
    pub agreement: f64,
    /// The product vanished (all mass underflowed): the belief was reset to uniform.
    pub reset_to_uniform: bool,
    /// Agreement relative to a uniform belief's (1 = no better than knowing nothing).
    pub agreement_ratio: f64,
    /// Share of uniform mass mixed in before this update.
    pub injected: f64,
    /// The relocaliser's belief replaced the tracked one after this update.
    pub relocalised: bool,
    /// The planes' share of their mass near their peak ([`ConfidenceParams`]; None for
    /// planes without mass).
    pub peak_share: Option<f64>,
    /// The floor the planes were floored at (`sensor_floor` unless confidence is on).
    pub plane_floor: f32,
}

/// The running averages of recovery (absent until the first update after a reset).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Agreement {
    slow: f64,
    fast: f64,
}

/// Grid-based Markov localisation over a backend.
///
/// Odometry is accumulated as a relative pose and applied to the volume only when the
/// belief is needed (before a correction, or on [`MarkovFilter::apply_motion`]), so a
/// 50 Hz odometry stream costs one volume pass per camera frame, and the noise of the
/// whole interval is computed from the whole motion (as nav2 does between updates).
///
/// On several floors it holds one volume per floor and each floor's probability; the
/// same motion moves every floor, the ramps then move mass between floors (see
/// [`crate::floors`]), and a sensor update multiplies each floor by its own plane (or one
/// plane for all: a sensor that cannot tell floors apart).
pub struct MarkovFilter {
    params: FilterParams,
    backends: Vec<Box<dyn VolumeBackend>>,
    floors: Floors,
    /// Each floor's probability, summing to 1.
    weights: Vec<f64>,
    acc: MotionAccumulator,
    pending: Pose2,
    has_pending: bool,
    /// The resampled planes: one per floor, or only the first when one plane serves all.
    lik: Vec<Vec<f32>>,
    /// The planes floored for the relocaliser's score and for the evidence (empty while
    /// neither is on): kept between updates so scoring does not allocate per plane.
    score_lik: Vec<Vec<f32>>,
    evidence_lik: Vec<Vec<f32>>,
    resets: u64,
    agreement: Option<Agreement>,
    /// The second, global belief ([`RelocaliserParams`]), with the CUSUM of its log
    /// predictive likelihood over the tracked one's, and how often it took over.
    relocaliser: Option<Box<MarkovFilter>>,
    cusum_nats: f64,
    last_gain_nats: Option<f64>,
    relocalisations: u64,
    /// The last plane's support of the belief and its running average
    /// ([`ExtractParams::ok_support`]); None before the first plane with a peak.
    support: Option<Support>,
    /// The planes' evidence for the belief, the last plane's and its running average
    /// ([`ExtractParams::evidence_floor`]); None while not scored or before a plane.
    evidence: Option<Support>,
    /// The share of `base_weight` drawn from the planes: the relocaliser's
    /// [`RelocaliserParams::from_plane`]; 0 for the tracked belief.
    base_from_plane: f64,
    /// The last planes' share of their mass near their peak (their floor follows from it).
    last_peak_share: Option<f64>,
    /// Whether a floor-by-floor sensor update ([`VolumeBackend::floor_by_floor`]) also
    /// reads each floor's pose while its volume is in cache (off for the relocaliser,
    /// whose pose is rarely asked for).
    extract_on_correct: bool,
    /// Each floor's pose as that update read it; valid while it holds one per floor
    /// (cleared whenever a volume changes after it).
    floor_estimates: Vec<PoseEstimate>,
}

/// The sensor update's mixture, the same for every floor: what each floor's prior and
/// [`Mix`] are made of.
struct Mixture {
    /// Share of the belief replaced (uniform + from the planes).
    injected: f64,
    /// Share spread uniformly over every floor.
    uniform: f64,
    /// Share drawn from the planes' excess over their floor.
    from_plane: f64,
    /// Each floor's plane's excess, and their total.
    excess: Vec<f64>,
    excess_total: f64,
    /// The planes' floor.
    plane_floor: f32,
}

/// A per-plane measure of the belief (the planes' support, their evidence): the last
/// plane's and the running average.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Support {
    last: f64,
    average: f64,
}

impl Support {
    /// `before` with `last` taken in at weight `alpha` (the first plane sets the average).
    fn after(before: Option<Self>, last: f64, alpha: f64) -> Self {
        let average = before.map_or(last, |s| s.average + alpha * (last - s.average));
        Self { last, average }
    }
}

impl MarkovFilter {
    /// A filter with a uniform belief on one level.
    pub fn new(params: FilterParams, backend: Box<dyn VolumeBackend>) -> Result<Self, GridError> {
        Self::with_floors(params, vec![backend], Floors::single())
    }

    /// A filter over `floors.count` floors, one backend (volume) each, uniform; with the
    /// relocaliser on, twice as many ([`FilterParams::volumes_for`]): the second half hold
    /// its belief.
    pub fn with_floors(
        params: FilterParams,
        mut backends: Vec<Box<dyn VolumeBackend>>,
        floors: Floors,
    ) -> Result<Self, GridError> {
        params.validate()?;
        floors.validate(&params.geometry)?;
        let need = params.volumes_for(floors.count);
        if backends.len() != need {
            return Err(GridError::Floors(format!(
                "{} floors need {need} volumes{}, got {}",
                floors.count,
                if need > floors.count {
                    " (the relocaliser holds a second belief)"
                } else {
                    ""
                },
                backends.len()
            )));
        }
        let relocaliser = if params.recovery.relocaliser.is_on() {
            let second = backends.split_off(floors.count);
            let mut second = Self::with_floors(params.relocaliser(), second, floors.clone())?;
            second.base_from_plane = params.recovery.relocaliser.from_plane;
            second.extract_on_correct = false;
            Some(Box::new(second))
        } else {
            None
        };
        if backends.iter().any(|b| *b.geometry() != params.geometry) {
            return Err(GridError::Geometry(
                "backend geometry differs from the filter's".into(),
            ));
        }
        let n = floors.count;
        let mut f = Self {
            acc: MotionAccumulator::new(params.geometry.ntheta).exact(params.exact_turns),
            lik: vec![vec![0.0; params.geometry.plane_len()]; n],
            score_lik: Vec::new(),
            evidence_lik: Vec::new(),
            params,
            backends,
            floors,
            weights: vec![1.0 / n as f64; n],
            pending: Pose2::default(),
            has_pending: false,
            resets: 0,
            agreement: None,
            relocaliser,
            cusum_nats: 0.0,
            last_gain_nats: None,
            support: None,
            evidence: None,
            relocalisations: 0,
            base_from_plane: 0.0,
            last_peak_share: None,
            extract_on_correct: true,
            floor_estimates: Vec::new(),
        };
        f.init_uniform()?;
        Ok(f)
    }

    /// Whether a sensor update also reads the pose (floor by floor, while each volume is
    /// in cache), so that [`Self::extract`] right after it costs nothing: benchmarks say
    /// which pass the work is in.
    pub fn reads_pose_on_correct(&self) -> bool {
        self.extract_on_correct && self.floor_by_floor()
    }

    /// Whether the sensor update runs floor by floor ([`VolumeBackend::floor_by_floor`]).
    fn floor_by_floor(&self) -> bool {
        self.backends.iter().all(|b| b.floor_by_floor())
    }

    /// The storeys and their ramps.
    pub fn floors(&self) -> &Floors {
        &self.floors
    }

    /// Each floor's probability.
    pub fn floor_probabilities(&self) -> &[f64] {
        &self.weights
    }

    /// The parameters the filter was built with.
    pub fn params(&self) -> &FilterParams {
        &self.params
    }

    /// The name of the backend holding the volume ([`VolumeBackend::name`]).
    pub fn backend_name(&self) -> &'static str {
        self.backends[0].name()
    }

    /// How often the belief collapsed and was reset to uniform.
    pub fn resets(&self) -> u64 {
        self.resets
    }

    /// By how much (nats) the relocaliser's belief predicted the last plane better than
    /// the tracked one (None without a relocaliser or before its first plane).
    pub fn relocaliser_gain_nats(&self) -> Option<f64> {
        self.last_gain_nats
    }

    /// The last planes' share of their mass near their peak and the floor that gave them
    /// ([`ConfidenceParams`]); None before the first plane with mass.
    pub fn plane_peak_share(&self) -> Option<(f64, f32)> {
        self.last_peak_share
            .map(|share| (share, self.plane_floor(Some(share))))
    }

    /// The floor for planes with this share near their peak ([`ConfidenceParams::floor`];
    /// the sensor floor for planes without mass).
    fn plane_floor(&self, peak_share: Option<f64>) -> f32 {
        let (confidence, floor) = (self.params.confidence, self.params.sensor_floor);
        peak_share.map_or(floor, |share| confidence.floor(share, floor))
    }

    /// Recovery's running averages of the agreement ratio, `(fast, slow)` (None before
    /// the first plane after a reset): the injected share follows `1 − fast / slow`.
    pub fn agreement_averages(&self) -> Option<(f64, f64)> {
        self.agreement.map(|a| (a.fast, a.slow))
    }

    /// The last plane's support of the belief and its running average, `(last, average)`
    /// ([`ExtractParams::ok_support`]; None before the first plane with a peak).
    pub fn support(&self) -> Option<(f64, f64)> {
        self.support.map(|s| (s.last, s.average))
    }

    /// With `exact_turns`, the rotation the motion holds back (below half a channel), in
    /// radians: every channel's mass points this much past its channel's heading, and the
    /// reported yaws include it. Otherwise 0.
    pub fn heading_held_rad(&self) -> f64 {
        self.acc.heading_offset_rad(&self.params.geometry)
    }

    /// How often the relocaliser's belief replaced the tracked one.
    pub fn relocalisations(&self) -> u64 {
        self.relocalisations
    }

    /// Global (re-)localisation: every pose on every floor equally likely (the
    /// relocaliser's belief too).
    pub fn init_uniform(&mut self) -> Result<(), GridError> {
        if let Some(r) = &mut self.relocaliser {
            r.init_uniform()?;
        }
        let n = self.params.geometry.len();
        self.clear_motion();
        let floors = self.backends.len();
        self.weights = vec![1.0 / floors as f64; floors];
        let ones = vec![1.0; n];
        self.backends.iter_mut().try_for_each(|b| b.load(&ones))
    }

    /// A Gaussian around `pose_in_map` with covariance over (x, y, yaw) in m², rad²
    /// (row-major, symmetric positive definite), on every floor alike (the floor is not
    /// known). Heading distance is circular.
    pub fn init_gaussian(
        &mut self,
        pose_in_map: Pose2,
        covariance: [[f64; 3]; 3],
    ) -> Result<(), GridError> {
        let values = gaussian_volume(&self.params.geometry, pose_in_map, covariance)?;
        self.clear_motion();
        let floors = self.backends.len();
        self.weights = vec![1.0 / floors as f64; floors];
        self.backends.iter_mut().try_for_each(|b| b.load(&values))
    }

    /// As [`Self::init_gaussian`], on floor `floor` only.
    pub fn init_gaussian_on_floor(
        &mut self,
        floor: usize,
        pose_in_map: Pose2,
        covariance: [[f64; 3]; 3],
    ) -> Result<(), GridError> {
        if floor >= self.backends.len() {
            return Err(GridError::Floors(format!(
                "floor {floor}: there are {}",
                self.backends.len()
            )));
        }
        let values = gaussian_volume(&self.params.geometry, pose_in_map, covariance)?;
        self.clear_motion();
        let ones = vec![1.0; values.len()];
        for (f, b) in self.backends.iter_mut().enumerate() {
            b.load(if f == floor { &values } else { &ones })?;
        }
        self.weights = (0..self.backends.len())
            .map(|f| if f == floor { 1.0 } else { 0.0 })
            .collect();
        Ok(())
    }

    fn clear_motion(&mut self) {
        self.agreement = None;
        self.support = None;
        self.evidence = None;
        self.cusum_nats = 0.0;
        self.acc.reset();
        self.pending = Pose2::default();
        self.has_pending = false;
        self.floor_estimates.clear();
    }

    /// Adds one odometry increment; nothing touches the volume yet.
    pub fn predict(&mut self, delta: &OdometryDelta) -> Result<(), GridError> {
        if !delta.is_finite() {
            return Err(GridError::NonFiniteOdometry);
        }
        if let Some(r) = &mut self.relocaliser {
            r.predict(delta)?;
        }
        self.pending = self.pending.compose(&delta.to_relative());
        self.has_pending = true;
        Ok(())
    }

    /// Adds the motion between two odometry readings.
    pub fn predict_between(&mut self, from_odom: &Pose2, to_odom: &Pose2) -> Result<(), GridError> {
        let d = OdometryDelta::between(from_odom, to_odom)?;
        self.predict(&d)
    }

    /// Applies the accumulated odometry to the volume now. Returns the step applied (None
    /// when there was nothing to apply).
    pub fn apply_motion(&mut self) -> Result<Option<MotionStep>, GridError> {
        let Some(step) = self.take_step() else {
            return Ok(None);
        };
        if !step.is_identity() {
            self.floor_estimates.clear();
            self.move_every_floor(&step)?;
        }
        Ok(Some(step))
    }

    /// Every floor moved by `step`, then every ramp crossed.
    fn move_every_floor(&mut self, step: &MotionStep) -> Result<(), GridError> {
        for b in &mut self.backends {
            b.motion(step)?;
        }
        for k in 0..self.floors.ramps.len() {
            self.cross_ramp(k)?;
        }
        Ok(())
    }

    /// The accumulated odometry as one motion step, now taken (None when there is none).
    fn take_step(&mut self) -> Option<MotionStep> {
        if !self.has_pending {
            return None;
        }
        let delta = OdometryDelta::from_relative(&self.pending);
        self.pending = Pose2::default();
        self.has_pending = false;
        let p = &self.params;
        Some(self.acc.step(&p.geometry, &p.noise, &p.kernel, &delta))
    }

    /// Moves the mass that motion carried across ramp `k`'s midpoint to the floor that
    /// position belongs to (mass-conserving; floor probabilities follow). Both its floors
    /// must have moved; the ramps are crossed in list order.
    fn cross_ramp(&mut self, k: usize) -> Result<(), GridError> {
        let ramp = self.floors.ramps[k];
        let (lo, hi) = (ramp.lower, ramp.lower + 1);
        let (upper_half, lower_half) = ramp.halves();
        // Out of the wrong floor: the lower floor's upper half, the upper floor's lower
        // half, in absolute (floor-weighted) mass.
        let up = self.take(lo, &upper_half)?;
        let down = self.take(hi, &lower_half)?;
        self.add(hi, &upper_half, &up)?;
        self.add(lo, &lower_half, &down)?;
        Ok(())
    }

    /// Whether no ramp at floor `f` is left to cross (the first `crossed` of them, in list
    /// order, are done).
    fn ramps_crossed(&self, f: usize, crossed: usize) -> bool {
        self.floors.ramps[crossed..]
            .iter()
            .all(|r| r.lower != f && r.lower + 1 != f)
    }

    /// Floor `f`'s sensor update with plane `plane` under `m`: the global mixture
    /// (1 − w)·b + w_u·U + w_p·P (U uniform over every floor, P the planes' excess
    /// normalised over every floor, w = w_u + w_p) is per floor a prior weight
    /// (1 − w)·w_f + w_u/F + w_p·Q_f/Q and shares of U and P over that weight. Returns the
    /// floor's absolute mass after it (0 for a floor with no prior).
    fn correct_floor(&mut self, f: usize, m: &Mixture, plane: usize) -> Result<f64, GridError> {
        let floors = self.backends.len() as f64;
        let geom = self.params.geometry;
        let (cells, theta) = (geom.len() as f64, geom.ntheta as f64);
        let plane_part = if m.from_plane > 0.0 {
            m.from_plane * m.excess[f] / m.excess_total
        } else {
            0.0
        };
        let prior = (1.0 - m.injected) * self.weights[f] + m.uniform / floors + plane_part;
        if prior <= 0.0 {
            return Ok(0.0);
        }
        let share_u = (m.uniform / floors / prior).min(1.0);
        let share_p = (plane_part / prior).min(1.0 - share_u);
        let mix = Mix {
            keep: (1.0 - share_u - share_p) as f32,
            uniform: (share_u / cells) as f32,
            from_plane: if share_p > 0.0 {
                (share_p / (theta * m.excess[f])) as f32
            } else {
                0.0
            },
            plane_floor: m.plane_floor,
        };
        let mass = self.backends[f].correct_mixed(&self.lik[plane], &mix)?;
        Ok(if mass.is_finite() && mass > 0.0 {
            prior * mass
        } else {
            0.0
        })
    }

    /// Floor `f`'s belief in `rect`, as absolute mass, taken out of the floor.
    fn take(&mut self, f: usize, rect: &CellRect) -> Result<Vec<f32>, GridError> {
        let w = self.weights[f];
        if w <= 0.0 {
            return Ok(Vec::new());
        }
        // The floor's mass as held (what motion carried off the map is gone, as on one
        // level); the backend renormalises what is left.
        let held = w * self.backends[f].held_mass()?;
        let mut t = self.backends[f].take_region(rect)?;
        let taken: f64 = t.iter().map(|&v| f64::from(v)).sum();
        self.weights[f] = held * (1.0 - taken).max(0.0);
        t.iter_mut()
            .for_each(|v| *v = (f64::from(*v) * held) as f32);
        Ok(t)
    }

    /// Adds absolute mass `values` (from [`Self::take`]) to floor `f` in `rect`.
    fn add(&mut self, f: usize, rect: &CellRect, values: &[f32]) -> Result<(), GridError> {
        let added: f64 = values.iter().map(|&v| f64::from(v)).sum();
        if values.is_empty() || added <= 0.0 {
            return Ok(());
        }
        let w = self.weights[f];
        let total = w + added;
        let scaled: Vec<f32> = values
            .iter()
            .map(|&v| (f64::from(v) / total) as f32)
            .collect();
        self.backends[f].add_region(rect, &scaled, (w / total) as f32)?;
        self.weights[f] = total;
        Ok(())
    }

    /// The planes resampled and floored at `floor` for scoring (the floor head's weights,
    /// with `floor_evidence` on, floored alike), into `out`, sized here once: the update
    /// keeps these buffers instead of allocating them per plane.
    fn floored_planes_into(
        params: &FilterParams,
        planes: &[PlaneView<'_>],
        floor: f32,
        out: &mut Vec<Vec<f32>>,
    ) -> Result<(), GridError> {
        let n = params.geometry.plane_len();
        out.resize_with(planes.len(), Vec::new);
        for lik in out.iter_mut() {
            lik.resize(n, 0.0);
        }
        let evidence = if params.floor_evidence > 0.0 {
            floor
        } else {
            0.0
        };
        Self::resample_planes(params, planes, floor, evidence, out)?;
        Ok(())
    }

    /// The planes resampled and floored at `floor` into `out` (one per plane), or with
    /// `floor_evidence` > 0 and several planes as [`resample_split`] does. Takes the
    /// params, not the filter, so the update can write into its own `lik`.
    fn resample_planes(
        params: &FilterParams,
        planes: &[PlaneView<'_>],
        floor: f32,
        floor_evidence: f32,
        out: &mut [Vec<f32>],
    ) -> Result<ResampleStats, GridError> {
        let (geom, exponent) = (&params.geometry, params.sensor_exponent);
        if floor_evidence > 0.0 && planes.len() > 1 {
            return resample_split(planes, geom, exponent, floor, floor_evidence, out);
        }
        let stats = sensor::resample(&planes[0], geom, exponent, floor, &mut out[0])?;
        for (plane, lik) in planes.iter().zip(out.iter_mut()).skip(1) {
            sensor::resample(plane, geom, exponent, floor, lik)?;
        }
        Ok(stats)
    }

    /// The sensor update: applies pending motion, then multiplies by the floored plane
    /// (on every floor alike: a sensor that cannot tell floors apart).
    pub fn correct(&mut self, plane: &PlaneView<'_>) -> Result<CorrectReport, GridError> {
        self.correct_floors(std::slice::from_ref(plane))
    }

    /// The sensor update with one plane per floor (`planes.len()` = floors), or one plane
    /// for every floor. The uniform mass of recovery is mixed over all floors.
    pub fn correct_floors(&mut self, planes: &[PlaneView<'_>]) -> Result<CorrectReport, GridError> {
        let floors = self.backends.len();
        if planes.len() != 1 && planes.len() != floors {
            return Err(GridError::Floors(format!(
                "{} planes for {floors} floors: give one, or one per floor",
                planes.len()
            )));
        }
        // Each plane resampled once; floor f multiplies by plane min(f, planes − 1). The
        // floor is the sensor's, or higher for planes spread over several places.
        let geom = self.params.geometry;
        let peak_share = sensor::planes_peak_share(planes, self.params.confidence.radius_m);
        let floor = self.plane_floor(peak_share);
        if peak_share.is_some() {
            self.last_peak_share = peak_share;
        }
        let evidence = self.params.floor_evidence;
        let resample = Self::resample_planes(&self.params, planes, floor, evidence, &mut self.lik)?;
        let plane_of = |f: usize| f.min(planes.len() - 1);
        self.floor_estimates.clear();
        // The relocaliser's prediction is scored with the tracked belief's floored planes
        // (against the update's normaliser), or with `score_floor`'s (against the tracked
        // belief's prediction scored alike); the evidence, with `evidence_floor`'s.
        let score_floor = if self.relocaliser.is_some() {
            self.params.recovery.relocaliser.score_floor as f32
        } else {
            0.0
        };
        let evidence_floor = self.params.extract.evidence_floor as f32;
        let marginals = if score_floor > 0.0 || evidence_floor > 0.0 {
            Some(self.floor_marginals()?)
        } else {
            None
        };
        let score_lik = if score_floor > 0.0 {
            Self::floored_planes_into(&self.params, planes, score_floor, &mut self.score_lik)?;
            Some(&self.score_lik[..])
        } else {
            None
        };
        let scored =
            |lik: &[Vec<f32>], m: &[f32]| predictive(m, lik, planes.len(), geom.plane_len());
        let first_score = match (score_lik, &marginals) {
            (Some(lik), Some(m)) => Some(scored(lik, m)),
            _ => None,
        };
        let evidence_nats = match &marginals {
            Some(m) if evidence_floor > 0.0 => {
                let lik = match score_lik {
                    Some(l) if score_floor == evidence_floor => l,
                    _ => {
                        Self::floored_planes_into(
                            &self.params,
                            planes,
                            evidence_floor,
                            &mut self.evidence_lik,
                        )?;
                        &self.evidence_lik[..]
                    }
                };
                let uniform = uniform_prediction(lik, planes.len(), floors);
                let e = scored(lik, m).ln() - uniform.ln();
                e.is_finite().then_some(e)
            }
            _ => None,
        };
        // The relocaliser's prediction, before it takes this plane in.
        let second_score = match self.relocaliser.as_mut() {
            Some(second) => {
                let marginals = second.floor_marginals()?;
                let score = scored(score_lik.unwrap_or(&self.lik[..]), &marginals);
                second.correct_floors(planes)?;
                Some(score)
            }
            None => None,
        };
        // The pending motion, applied below (floor by floor where the backend prefers it).
        let step = self.take_step().filter(|s| !s.is_identity());
        let r = self.params.recovery;
        let adaptive = match self.agreement {
            Some(a) if a.slow > 0.0 => r.max_weight * (1.0 - a.fast / a.slow).max(0.0),
            _ => 0.0,
        };
        // The planes' peaks have lain away from the belief: some mass goes to them.
        let unsupported = match self.support {
            Some(s) if s.average < r.unsupported_below => {
                r.unsupported_weight * (1.0 - s.average / r.unsupported_below)
            }
            _ => 0.0,
        };
        // The relocaliser's base share drawn from the planes (0 for the tracked belief).
        let base_plane = r.base_weight * self.base_from_plane;
        // Where each floor's plane rises above its floor: what the plane's share is drawn
        // from (every θ alike); a plane that says nothing anywhere leaves it uniform.
        // Summed only when some mass is to be drawn from it.
        let excess: Vec<f64> = if adaptive * r.from_plane + unsupported + base_plane > 0.0 {
            (0..floors)
                .map(|f| {
                    self.lik[plane_of(f)]
                        .iter()
                        .map(|&l| f64::from((l - floor).max(0.0)))
                        .sum()
                })
                .collect()
        } else {
            vec![0.0; floors]
        };
        let excess_total: f64 = excess.iter().sum();
        // Without a peak anywhere the support's share is not drawn at all.
        let unsupported = if excess_total > 0.0 { unsupported } else { 0.0 };
        let from_plane = if excess_total > 0.0 {
            (adaptive * r.from_plane + unsupported + base_plane).min(1.0)
        } else {
            0.0
        };
        let injected = (r.base_weight + adaptive + unsupported).min(1.0);
        let uniform = injected - from_plane;
        let mixture = Mixture {
            injected,
            uniform,
            from_plane,
            excess,
            excess_total,
            plane_floor: floor,
        };
        let mut masses = vec![0.0; floors];
        if self.floor_by_floor() {
            // Each floor moved, its ramps crossed once both their floors have moved (in
            // list order), then corrected and its pose read while its volume is in cache.
            // Without motion no ramp is crossed, so none is waited for.
            let extract_each = self.extract_on_correct;
            let mut estimates = Vec::with_capacity(floors);
            let nramps = self.floors.ramps.len();
            let (mut crossed, mut done) = (if step.is_some() { 0 } else { nramps }, 0);
            for f in 0..floors {
                if let Some(step) = &step {
                    self.backends[f].motion(step)?;
                    while crossed < nramps && self.floors.ramps[crossed].lower < f {
                        self.cross_ramp(crossed)?;
                        crossed += 1;
                    }
                }
                while done <= f && self.ramps_crossed(done, crossed) {
                    masses[done] = self.correct_floor(done, &mixture, plane_of(done))?;
                    if extract_each {
                        estimates.push(self.backends[done].extract(&self.params.extract)?);
                    }
                    done += 1;
                }
            }
            if extract_each {
                self.floor_estimates = estimates;
            }
        } else {
            if let Some(step) = &step {
                self.move_every_floor(step)?;
            }
            for (f, m) in masses.iter_mut().enumerate() {
                *m = self.correct_floor(f, &mixture, plane_of(f))?;
            }
        }
        let agreement: f64 = masses.iter().sum();
        let reset = !(agreement.is_finite() && agreement > 0.0);
        let uniform_agreement = uniform_prediction(&self.lik, planes.len(), floors);
        let ratio = if uniform_agreement > 0.0 {
            agreement / uniform_agreement
        } else {
            1.0
        };
        // The belief's share of the plane's peak above the floor; a plane flat at its
        // floor says nothing and leaves the average as it was.
        let peak = (0..floors)
            .flat_map(|f| self.lik[plane_of(f)].iter())
            .fold(f32::MIN, |m, &l| m.max(l));
        let height = f64::from(peak) - f64::from(floor);
        if height > 1e-6 && agreement.is_finite() {
            let last = ((agreement - f64::from(floor)) / height).clamp(0.0, 1.0);
            self.support = Some(Support::after(
                self.support,
                last,
                self.params.extract.support_alpha,
            ));
        }
        if let Some(last) = evidence_nats {
            let a = self.params.extract.evidence_alpha;
            self.evidence = Some(Support::after(self.evidence, last, a));
        }
        let mut relocalised = false;
        if reset {
            self.resets += 1;
            self.init_uniform()?;
        } else {
            for (w, m) in self.weights.iter_mut().zip(&masses) {
                *w = m / agreement;
            }
            if ratio.is_finite() {
                self.agreement = Some(match self.agreement {
                    None => Agreement {
                        slow: ratio,
                        fast: ratio,
                    },
                    Some(a) => Agreement {
                        slow: a.slow + r.alpha_slow * (ratio - a.slow),
                        fast: a.fast + r.alpha_fast * (ratio - a.fast),
                    },
                });
            }
            // Last: a hand-over replaces the floors' weights and averages just set.
            if let Some(score) = second_score {
                relocalised = self.test_relocaliser(score, first_score.unwrap_or(agreement))?;
            }
        }
        Ok(CorrectReport {
            resample,
            agreement,
            reset_to_uniform: reset,
            agreement_ratio: ratio,
            injected,
            relocalised,
            peak_share,
            plane_floor: floor,
        })
    }

    /// One CUSUM step of "the relocaliser predicts the planes better" (its predictive
    /// likelihood `second_score` against the tracked belief's `tracked_score`: the
    /// update's normaliser, recovery's mixed-in share included, or with `score_floor`
    /// its prediction scored alike); past the threshold, the tracked belief becomes the
    /// relocaliser's if that one is sure of a pose the tracked belief does not hold
    /// (another mode or floor). Returns whether it did.
    fn test_relocaliser(
        &mut self,
        second_score: f64,
        tracked_score: f64,
    ) -> Result<bool, GridError> {
        let gain = second_score.ln() - tracked_score.ln();
        self.last_gain_nats = gain.is_finite().then_some(gain);
        if !gain.is_finite() {
            return Ok(false);
        }
        let params = self.params.recovery.relocaliser;
        self.cusum_nats = (self.cusum_nats + gain - params.drift_nats).max(0.0);
        let Some(second) = self.relocaliser.as_mut() else {
            return Ok(false);
        };
        if !params.hand_over || self.cusum_nats < params.switch_nats {
            return Ok(false);
        }
        // The lead is kept while the second belief is not yet sure of a pose away from
        // the tracked one: it is evidence all the same, and the hand-over waits for it.
        let proposal = second.extract()?;
        if proposal.status != extract::PoseStatus::Ok {
            return Ok(false);
        }
        let tracked = self.extract()?;
        let p = proposal.pose_in_map;
        let q = tracked.pose_in_map;
        let apart = (p.x_m - q.x_m).hypot(p.y_m - q.y_m) >= self.params.extract.mode_separation_m
            || proposal.floor != tracked.floor;
        if !apart {
            return Ok(false);
        }
        let Some(second) = self.relocaliser.as_mut() else {
            return Ok(false);
        };
        self.floor_estimates.clear();
        for (b, s) in self.backends.iter_mut().zip(second.backends.iter_mut()) {
            b.load(&s.read()?)?;
        }
        self.weights.clone_from(&second.weights);
        // Its remainders are those of the mass now copied.
        self.acc.clone_from(&second.acc);
        self.cusum_nats = 0.0;
        self.agreement = None;
        self.support = None;
        self.evidence = None;
        self.relocalisations += 1;
        Ok(true)
    }

    /// The current estimate (pending odometry is applied first). On several floors:
    /// every floor's modes weighted by its probability, strongest first; the pose is the
    /// dominant mode's floor's; the entropy is the floors' plus their mean.
    pub fn extract(&mut self) -> Result<PoseEstimate, GridError> {
        self.apply_motion()?;
        let params = self.params.extract;
        let mut estimate = if self.floor_estimates.len() == self.backends.len() {
            // As the sensor update read them, on volumes untouched since.
            if self.backends.len() == 1 {
                self.floor_estimates[0].clone()
            } else {
                combine_floors(&params, &self.weights, self.floor_estimates.clone())
            }
        } else if self.backends.len() == 1 {
            self.backends[0].extract(&params)?
        } else {
            let mut per_floor = Vec::with_capacity(self.backends.len());
            for b in &mut self.backends {
                per_floor.push(b.extract(&params)?);
            }
            combine_floors(&params, &self.weights, per_floor)
        };
        // The channels' headings plus the rotation the accumulator holds back.
        let held_rad = self.heading_held_rad();
        if held_rad != 0.0 {
            let turn = |p: &mut Pose2| p.yaw_rad = wrap_angle(p.yaw_rad + held_rad);
            turn(&mut estimate.pose_in_map);
            estimate
                .modes
                .iter_mut()
                .for_each(|m| turn(&mut m.pose_in_map));
        }
        estimate.status = extract::reported_status(
            &params,
            &estimate.modes,
            estimate.floor_probability(),
            self.doubts_its_belief(),
        );
        Ok(estimate)
    }

    /// Whether an `ok` pose is reported `ambiguous` whatever its modes: the relocaliser
    /// leads ([`Self::doubted`]), the planes' running support is below `ok_support`, or
    /// their running evidence below `ok_evidence_nats`.
    pub fn doubts_its_belief(&self) -> bool {
        let e = &self.params.extract;
        let unsupported = self.support.is_some_and(|s| s.average < e.ok_support);
        let spoken_against = match (e.ok_evidence_nats, self.evidence) {
            (Some(at_least), Some(s)) => s.average < at_least,
            _ => false,
        };
        self.doubted() || unsupported || spoken_against
    }

    /// The planes' evidence for the belief ([`ExtractParams::evidence_floor`]): the last
    /// plane's and its running average, in nats over a uniform belief; None while not
    /// scored.
    pub fn evidence_nats(&self) -> Option<(f64, f64)> {
        self.evidence.map(|s| (s.last, s.average))
    }

    /// Whether the relocaliser's belief has lately explained the planes `doubt_nats`
    /// better than the tracked one (so an `ok` pose is reported `ambiguous`).
    pub fn doubted(&self) -> bool {
        let d = self.params.recovery.relocaliser.doubt_nats;
        self.relocaliser.is_some() && d > 0.0 && self.cusum_nats >= d
    }

    /// The normalised belief (a copy, `[F × Θ × Y × X]`; `[Θ × Y × X]` on one level).
    pub fn belief(&mut self) -> Result<Vec<f32>, GridError> {
        self.apply_motion()?;
        let mut out = Vec::with_capacity(self.params.geometry.len() * self.backends.len());
        for (b, &w) in self.backends.iter_mut().zip(&self.weights) {
            out.extend(b.read()?.into_iter().map(|v| (f64::from(v) * w) as f32));
        }
        Ok(out)
    }

    /// The normalised xy marginal over every floor (`X × Y`).
    pub fn xy_marginal(&mut self) -> Result<Vec<f32>, GridError> {
        self.apply_motion()?;
        if self.backends.len() == 1 {
            return self.backends[0].xy_marginal();
        }
        let mut out = vec![0.0f32; self.params.geometry.plane_len()];
        for (b, &w) in self.backends.iter_mut().zip(&self.weights) {
            for (o, v) in out.iter_mut().zip(b.xy_marginal()?) {
                *o += (f64::from(v) * w) as f32;
            }
        }
        Ok(out)
    }

    /// Each floor's normalised xy marginal times the floor's probability (`F × X × Y`).
    pub fn floor_marginals(&mut self) -> Result<Vec<f32>, GridError> {
        self.apply_motion()?;
        let mut out = Vec::with_capacity(self.params.geometry.plane_len() * self.backends.len());
        for (b, &w) in self.backends.iter_mut().zip(&self.weights) {
            out.extend(
                b.xy_marginal()?
                    .into_iter()
                    .map(|v| (f64::from(v) * w) as f32),
            );
        }
        Ok(out)
    }
}

/// A `[Θ × Y × X]` Gaussian (unnormalised), circular in θ.
pub fn gaussian_volume(
    geom: &GridGeometry,
    mean: Pose2,
    cov: [[f64; 3]; 3],
) -> Result<Vec<f32>, GridError> {
    if !mean.is_finite() || cov.iter().flatten().any(|v| !v.is_finite()) {
        return Err(GridError::InitialPose(
            "mean and covariance must be finite".into(),
        ));
    }
    let inv = invert_spd3(&cov).ok_or_else(|| {
        GridError::InitialPose("covariance is not symmetric positive definite".into())
    })?;
    let p = geom.plane_len();
    let mut out = vec![0.0f32; geom.len()];
    for (c, plane) in out.chunks_mut(p).enumerate() {
        let dt = wrap_angle(geom.theta_rad(c) - mean.yaw_rad);
        for iy in 0..geom.ny {
            let dy = geom.cell_centre_y_m(iy as f64) - mean.y_m;
            for ix in 0..geom.nx {
                let dx = geom.cell_centre_x_m(ix as f64) - mean.x_m;
                let d = [dx, dy, dt];
                let mut q = 0.0;
                for i in 0..3 {
                    for j in 0..3 {
                        q += d[i] * inv[i][j] * d[j];
                    }
                }
                plane[iy * geom.nx + ix] = (-0.5 * q).exp() as f32;
            }
        }
    }
    if out.iter().all(|&v| v == 0.0) {
        // Narrower than a cell or off the map: put all mass in the nearest cell.
        let (u, v) = geom.to_cell(mean.x_m, mean.y_m);
        let ix = u.round().clamp(0.0, (geom.nx - 1) as f64) as usize;
        let iy = v.round().clamp(0.0, (geom.ny - 1) as f64) as usize;
        let c = geom.to_channel(mean.yaw_rad).round() as usize % geom.ntheta;
        out[geom.index(c, iy, ix)] = 1.0;
    }
    Ok(out)
}

/// One estimate from each floor's (each normalised on its floor) and the floors'
/// probabilities. Modes at the same place on several floors (within
/// `mode_separation_m`) are one position with the floors' summed mass, on the floor
/// that holds most of it: the status says how sure the position is, `floor_probability`
/// how sure its floor. The status is the position's; [`MarkovFilter::extract`] makes it
/// `ambiguous` where the floor is less sure than `ok_floor_probability`.
fn combine_floors(
    params: &ExtractParams,
    weights: &[f64],
    per_floor: Vec<PoseEstimate>,
) -> PoseEstimate {
    let mut weighted: Vec<extract::Mode> = Vec::new();
    let mut entropy = 0.0;
    for (f, (e, &w)) in per_floor.iter().zip(weights).enumerate() {
        if w > 0.0 {
            entropy += w * (e.entropy_nats - w.ln());
        }
        weighted.extend(e.modes.iter().map(|m| extract::Mode {
            mass: m.mass * w,
            floor: f,
            ..*m
        }));
    }
    weighted.sort_by(|a, b| b.mass.total_cmp(&a.mass));
    // Strongest first, so each merged mode keeps its strongest floor's pose; a mode
    // joins the nearest merged one within reach that has nothing from its floor yet.
    let mut modes: Vec<(extract::Mode, Vec<usize>)> = Vec::new();
    for m in weighted {
        let p = m.pose_in_map;
        let target = modes
            .iter_mut()
            .filter(|(_, floors)| !floors.contains(&m.floor))
            .map(|o| {
                let d = (o.0.pose_in_map.x_m - p.x_m).hypot(o.0.pose_in_map.y_m - p.y_m);
                (d, o)
            })
            .filter(|(d, _)| *d < params.mode_separation_m)
            .min_by(|a, b| a.0.total_cmp(&b.0));
        match target {
            Some((_, (o, floors))) => {
                o.mass += m.mass;
                floors.push(m.floor);
            }
            None => modes.push((m, vec![m.floor])),
        }
    }
    let mut modes: Vec<extract::Mode> = modes.into_iter().map(|(m, _)| m).collect();
    modes.sort_by(|a, b| b.mass.total_cmp(&a.mass));
    modes.truncate(params.top_k);
    let floor = modes.first().map_or_else(
        || {
            weights
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.total_cmp(b.1))
                .map_or(0, |(f, _)| f)
        },
        |m| m.floor,
    );
    let dominant = &per_floor[floor];
    // The floor's own condition is applied with the filter's doubt (`reported_status`).
    let status = extract::status_of(params, &modes);
    PoseEstimate {
        pose_in_map: dominant.pose_in_map,
        covariance: dominant.covariance,
        status,
        entropy_nats: entropy,
        modes,
        floor,
        floor_probabilities: weights.to_vec(),
    }
}

/// Inverse of a symmetric positive definite 3 × 3 matrix (None otherwise).
fn invert_spd3(m: &[[f64; 3]; 3]) -> Option<[[f64; 3]; 3]> {
    for i in 0..3 {
        for j in 0..3 {
            if (m[i][j] - m[j][i]).abs() > 1e-9 * (m[i][i].abs() + m[j][j].abs()) {
                return None;
            }
        }
    }
    // Sylvester's criterion.
    let d1 = m[0][0];
    let d2 = m[0][0] * m[1][1] - m[0][1] * m[1][0];
    let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
    if !(d1 > 0.0 && d2 > 0.0 && det > 0.0) {
        return None;
    }
    let mut inv = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            let (a, b) = ((j + 1) % 3, (j + 2) % 3);
            let (c, d) = ((i + 1) % 3, (i + 2) % 3);
            inv[i][j] = (m[a][c] * m[b][d] - m[a][d] * m[b][c]) / det;
        }
    }
    Some(inv)
}

/// A belief's predictive likelihood of `planes` resampled planes: its floors' xy
/// marginals (`plane_len` cells each) against floor f's, `lik[min(f, planes − 1)]`.
fn predictive(marginals: &[f32], lik: &[Vec<f32>], planes: usize, plane_len: usize) -> f64 {
    marginals
        .chunks(plane_len)
        .enumerate()
        .map(|(f, m)| {
            m.iter()
                .zip(&lik[f.min(planes - 1)])
                .map(|(&m, &l)| f64::from(m) * f64::from(l))
                .sum::<f64>()
        })
        .sum()
}

/// A uniform belief's predictive likelihood of `planes` resampled planes over `floors`
/// floors: every floor alike, each floor's plane's mean.
fn uniform_prediction(lik: &[Vec<f32>], planes: usize, floors: usize) -> f64 {
    let mean = |l: &[f32]| l.iter().map(|&v| v as f64).sum::<f64>() / l.len().max(1) as f64;
    (0..floors)
        .map(|f| mean(&lik[f.min(planes - 1)]))
        .sum::<f64>()
        / floors as f64
}

/// `floor_evidence`'s likelihoods: the planes' sum (the floor-blind plane) resampled
/// and floored once into `lik[0]`, then floor f's copy scaled by
/// `max(m_f / m_top, floor_evidence)` (m: a plane's mass). A cell invalid in any plane
/// is invalid in the sum (counted, and floored). The planes must share one raster.
fn resample_split(
    planes: &[PlaneView<'_>],
    geom: &GridGeometry,
    exponent: f32,
    floor: f32,
    floor_evidence: f32,
    lik: &mut [Vec<f32>],
) -> Result<ResampleStats, GridError> {
    // No separate check of `first`: the summed view carries its header and a payload
    // of its length, and `sensor::resample` validates that.
    let first = planes[0];
    let same_raster = |p: &PlaneView<'_>| {
        p.width == first.width
            && p.height == first.height
            && p.cell_m == first.cell_m
            && p.origin_x_m == first.origin_x_m
            && p.origin_y_m == first.origin_y_m
            && p.data.len() == first.data.len()
    };
    if let Some(f) = planes.iter().position(|p| !same_raster(p)) {
        return Err(GridError::Floors(format!(
            "floor_evidence sums the planes, but floor {f}'s plane lies on another raster than floor 0's"
        )));
    }
    let mut sum = vec![0.0f32; first.data.len()];
    let mut mass = vec![0.0f64; planes.len()];
    for (plane, m) in planes.iter().zip(&mut mass) {
        for (s, &v) in sum.iter_mut().zip(plane.data) {
            if v.is_finite() && v >= 0.0 {
                *s += v;
                *m += f64::from(v);
            } else {
                *s = f32::NAN;
            }
        }
    }
    let summed = PlaneView {
        data: &sum,
        ..first
    };
    let stats = sensor::resample(&summed, geom, exponent, floor, &mut lik[0])?;
    let top = mass.iter().copied().fold(0.0, f64::max);
    let weight = |m: f64| {
        if top > 0.0 {
            ((m / top) as f32).max(floor_evidence)
        } else {
            1.0
        }
    };
    let (base, rest) = lik.split_at_mut(1);
    for (lik, &m) in rest.iter_mut().zip(&mass[1..]) {
        let w = weight(m);
        for (o, &b) in lik.iter_mut().zip(&base[0]) {
            *o = b * w;
        }
    }
    let w0 = weight(mass[0]);
    if w0 < 1.0 {
        base[0].iter_mut().for_each(|l| *l *= w0);
    }
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn invert_spd3_inverts() {
        let m = [[2.0, 0.3, 0.1], [0.3, 1.5, -0.2], [0.1, -0.2, 0.7]];
        let inv = invert_spd3(&m).unwrap();
        for i in 0..3 {
            for j in 0..3 {
                let v: f64 = (0..3).map(|k| m[i][k] * inv[k][j]).sum();
                assert!((v - if i == j { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
        assert!(invert_spd3(&[[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]]).is_none());
        assert!(invert_spd3(&[[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]).is_none());
    }
}
