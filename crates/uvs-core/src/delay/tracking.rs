//! The parts of the `tracking` method, beyond the paper: the robot's image position filtered
//! at frame time and re-propagated with odometry (a delayed-state filter), and the target
//! tracked in the plane from its image offset to the robot.
//!
//! At the newest frame s the estimation state is kept *at s*: the robot's filtered image
//! position f̃_s (a Kalman filter whose prediction from frame s' to s is Ĵ·(p_s − p_s'), the
//! odometry of the very frames) and the target's plane position in the odometry frame,
//! measured as z_s = p_s + Ĵ⁺(g_s − f̃_s): the image offset, small once the robot is near the
//! target, is all that Ĵ maps. Its covariance is Ĵ⁺(σ²I + P_f)Ĵ⁺ᵀ plus, with `offset_noise`,
//! (`offset_rel`·‖Ĵ⁺(g_s − f̃_s)‖)²I: a large offset is mapped by a Jacobian of another place
//! and with Ĵ's own error, so the first measurements of a far target barely move the track.
//! A far sighting (its offset above `remap_above_mm`) is mapped instead by the camera's
//! plane-to-image homography learnt from the robot's own frames ([`PlaneHomography`]), and is
//! mapped again, against the robot's own frame, once the robot has been near where its target
//! was; the bank then runs again over the kept sightings ([`PlaneTarget`]). The target's track
//! is a [`ModelBank`] of plane motion models; at tick k the controller gets
//! f̂_k = f̃_s + Σ Ĵ Δp (as the Smith predictor), ĝ_k = f̂_k + Ĵ(q̂_k − p_k) and the
//! feed-forward Ĵ(q̂_{k+1} − q̂_k), all from the state at s re-propagated to now.

use crate::homography::PlaneHomography;
use crate::track::{ModelBank, MotionModel, MotionNoise};
use nalgebra::{Matrix2, SMatrix, SVector, Vector2};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::fmt;

/// Which motion models the target's bank runs (a list of names in configs).
#[derive(Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "Vec<MotionModel>", into = "Vec<MotionModel>")]
pub struct ModelSet([bool; 3]);

impl ModelSet {
    /// Every model.
    pub const ALL: ModelSet = ModelSet([true; 3]);

    /// The default bank: constant acceleration and the coordinated turn. A constant velocity
    /// is the turn model without a turn; in the bank beside them it won the forecast scores
    /// while the approach's sightings were being remapped, and its straight forecasts made
    /// `configs/paper-ring.toml` 4.45 mm at h = 6 against 3.56 (see README, "Beyond the
    /// paper").
    pub const DEFAULT: ModelSet = ModelSet([false, true, true]);

    /// The models in the set, in bank order.
    pub fn models(&self) -> impl Iterator<Item = MotionModel> + '_ {
        MotionModel::ALL
            .into_iter()
            .zip(self.0)
            .filter_map(|(m, on)| on.then_some(m))
    }
}

impl fmt::Debug for ModelSet {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_list().entries(self.models()).finish()
    }
}

impl TryFrom<Vec<MotionModel>> for ModelSet {
    type Error = &'static str;
    fn try_from(list: Vec<MotionModel>) -> Result<Self, Self::Error> {
        if list.is_empty() {
            return Err(
                "at least one of constant_velocity, constant_acceleration, coordinated_turn",
            );
        }
        let mut on = [false; 3];
        for m in list {
            on[m.index()] = true;
        }
        Ok(ModelSet(on))
    }
}

impl From<ModelSet> for Vec<MotionModel> {
    fn from(set: ModelSet) -> Self {
        set.models().collect()
    }
}

/// Settings of the `tracking` method (the `[compensation.tracking]` section); its parts are
/// switches, so an ablation can say what each buys.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackingConfig {
    /// Filter the robot's image position at frame time (prediction Ĵ·Δp of the frames'
    /// odometry); off: the newest frame's raw position.
    pub robot_filter: bool,
    /// Track the target in the plane from its offset to the robot; off: in the image, with
    /// `compensation.target`'s polynomial.
    pub plane_target: bool,
    /// Let an offset measurement's noise grow with the offset (`offset_rel`).
    pub offset_noise: bool,
    /// Map a far sighting again once the robot has driven nearer to where it was, and run the
    /// bank again ([`PlaneTarget`]); off: each sighting mapped once, against its own frame.
    pub remap: bool,
    /// Sightings whose residual offset is larger than this (mm) are mapped again.
    pub remap_above_mm: f64,
    /// Map far sightings by the camera's plane-to-image homography, learnt from the robot's
    /// own frames ([`PlaneHomography`]); off: by Ĵ⁺ of the nearest robot frame.
    pub homography: bool,
    /// The homography's forgetting factor per frame.
    pub homography_lambda: f64,
    /// Prior σ of the homography's perspective terms, per 100 mm.
    pub homography_perspective: f64,
    /// Relative error of an offset mapped by the homography.
    pub homography_rel: f64,
    /// The motion models of the target's bank (one: no choice).
    pub models: ModelSet,
    /// σ of each image feature coordinate the filters assume, px.
    pub pixel_sigma_px: f64,
    /// Relative error of an offset mapped by Ĵ⁺ (per unit of offset).
    pub offset_rel: f64,
    /// Measure the target's velocity from its image motion between sightings while it is far
    /// (residual above `remap_above_mm`): that motion is mapped with Ĵ's error on the
    /// target's own motion, not on the robot's, as the offsets' change is.
    pub image_velocity: bool,
    /// Relative error of an image velocity mapped by Ĵ⁺.
    pub velocity_rel: f64,
    /// Relative error of Ĵ·Δp, the robot filter's prediction between frames.
    pub motion_rel: f64,
    /// The motion models' process noise and priors.
    pub motion: MotionNoise,
}

impl Default for TrackingConfig {
    fn default() -> Self {
        Self {
            robot_filter: true,
            plane_target: true,
            offset_noise: true,
            remap: true,
            remap_above_mm: 10.0,
            homography: true,
            homography_lambda: 0.99,
            homography_perspective: 0.1,
            homography_rel: 0.02,
            models: ModelSet::DEFAULT,
            pixel_sigma_px: 0.5,
            offset_rel: 0.1,
            image_velocity: true,
            velocity_rel: 0.1,
            motion_rel: 0.05,
            motion: MotionNoise::default(),
        }
    }
}

/// The robot's image position filtered at frame time (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotImageFilter<const M: usize, const N: usize> {
    state: Option<FilteredImage<M, N>>,
}

/// The state of a [`RobotImageFilter`]: at frame `seq`, the filtered image, its covariance and
/// the odometry at that frame.
#[derive(Debug, Clone, Copy, PartialEq)]
struct FilteredImage<const M: usize, const N: usize> {
    seq: u64,
    image: SVector<f64, M>,
    cov: SMatrix<f64, M, M>,
    at: SVector<f64, N>,
}

impl<const M: usize, const N: usize> Default for RobotImageFilter<M, N> {
    fn default() -> Self {
        Self { state: None }
    }
}

impl<const M: usize, const N: usize> RobotImageFilter<M, N> {
    /// Starts again from the next observation.
    pub fn reset(&mut self) {
        self.state = None;
    }

    /// The filtered position at the newest frame: (seq, f̃, covariance).
    pub fn state(&self) -> Option<(u64, SVector<f64, M>, SMatrix<f64, M, M>)> {
        self.state.map(|s| (s.seq, s.image, s.cov))
    }

    /// Takes frame `seq`: predicts from the last frame with `jacobian`·(odometry − the last
    /// frame's odometry), then updates with `observed` (σ = `sigma` px per coordinate) if the
    /// frame showed the robot. Without a usable prediction (first frame, odometry missing,
    /// `jacobian` None) it starts again from `observed`.
    pub fn observe(
        &mut self,
        seq: u64,
        observed: Option<&SVector<f64, M>>,
        odometry: Option<SVector<f64, N>>,
        jacobian: Option<&SMatrix<f64, M, N>>,
        sigma: f64,
        motion_rel: f64,
    ) {
        let r = SMatrix::<f64, M, M>::identity() * (sigma * sigma).max(1e-12);
        let state = |image, cov, at| FilteredImage {
            seq,
            image,
            cov,
            at,
        };
        let predicted = match (self.state, odometry, jacobian) {
            (Some(s), Some(now), Some(j)) if seq > s.seq => {
                let df = j * (now - s.at);
                let q = (motion_rel * df.norm()).powi(2) + 1e-9;
                Some((
                    s.image + df,
                    s.cov + SMatrix::<f64, M, M>::identity() * q,
                    now,
                ))
            }
            _ => None,
        };
        self.state = match (predicted, observed) {
            (Some((f, p, at)), Some(z)) => {
                let k = (p + r).try_inverse().map(|s_inv| p * s_inv);
                match k {
                    Some(k) => {
                        let i_k = SMatrix::<f64, M, M>::identity() - k;
                        let p = i_k * p * i_k.transpose() + k * r * k.transpose();
                        Some(state(f + k * (z - f), (p + p.transpose()) * 0.5, at))
                    }
                    None => Some(state(*z, r, at)),
                }
            }
            (Some((f, p, at)), None) => Some(state(f, p, at)),
            (None, Some(z)) => odometry.map(|at| state(*z, r, at)),
            (None, None) => None,
        }
        .filter(|s| crate::all_finite(&s.image) && crate::all_finite(&s.cov));
    }
}

/// How many frames of the robot and sightings of the target the [`PlaneTarget`] keeps.
pub const MEMORY: usize = 64;

/// A frame of the robot the target is mapped against: where the robot was (odometry), its
/// filtered image there and that image's covariance, and the left inverse of Ĵ there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Landmark<const M: usize> {
    /// The frame.
    pub seq: u64,
    /// The robot's odometry at the frame, mm.
    pub at: Vector2<f64>,
    /// The robot's filtered image at the frame, px.
    pub image: SVector<f64, M>,
    /// That image's covariance, px².
    pub cov: SMatrix<f64, M, M>,
    /// Ĵ⁺ at the frame.
    pub j_inv: SMatrix<f64, 2, M>,
}

/// A sighting of the target, and its current mapping to the plane.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Sighting<const M: usize> {
    seq: u64,
    image: SVector<f64, M>,
    horizon: u64,
    /// The nearest robot frame's odometry and the plane offset from it by its Ĵ⁺, and the
    /// plane position.
    anchor: Vector2<f64>,
    residual: Vector2<f64>,
    z: Vector2<f64>,
    r: Matrix2<f64>,
    /// The velocity measured from the image motion since the previous sighting, if far.
    velocity: Option<(Vector2<f64>, Matrix2<f64>)>,
}

/// The target tracked in the plane (see the module docs): sightings mapped against the robot's
/// own frames, a [`ModelBank`] over them.
///
/// A sighting is mapped against the kept robot frame whose image is nearest in the plane:
/// z = p_j + Ĵ_j⁺(g − f̃_j). At first that is the newest frame, whose offset may be hundreds of
/// mm and carries the mapping error of a Jacobian from elsewhere. Once the robot has driven
/// past where a far sighting's target was, that sighting is mapped again against the nearer
/// frame (the robot's own path calibrates the uncalibrated camera there), and the bank is run
/// again over the kept sightings, so what the approach got wrong does not stay in the track.
#[derive(Debug, Clone)]
pub struct PlaneTarget<const M: usize> {
    config: TrackingConfig,
    bank: ModelBank,
    landmarks: VecDeque<Landmark<M>>,
    sightings: VecDeque<Sighting<M>>,
    homography: PlaneHomography,
    replays: u64,
}

impl<const M: usize> PlaneTarget<M> {
    /// A tracker with the given settings.
    pub fn new(config: TrackingConfig) -> Self {
        let models: Vec<_> = config.models.models().collect();
        Self {
            bank: ModelBank::new(&models, config.motion),
            landmarks: VecDeque::with_capacity(MEMORY),
            sightings: VecDeque::with_capacity(MEMORY),
            homography: PlaneHomography::new(
                config.homography_lambda,
                config.homography_perspective,
            ),
            replays: 0,
            config,
        }
    }

    /// How often the bank was run again over remapped sightings.
    pub fn replays(&self) -> u64 {
        self.replays
    }

    /// The bank of motion models.
    pub fn bank(&self) -> &ModelBank {
        &self.bank
    }

    /// The kept sightings as they are now mapped: (frame, plane position), oldest first.
    pub fn sightings(&self) -> impl Iterator<Item = (u64, Vector2<f64>)> + '_ {
        self.sightings.iter().map(|s| (s.seq, s.z))
    }

    /// The plane position of a sighting `image` mapped against `lm`, its residual offset and
    /// its covariance.
    fn map(&self, lm: &Landmark<M>, image: &SVector<f64, M>) -> (Vector2<f64>, Matrix2<f64>) {
        let c = &self.config;
        let residual = lm.j_inv * (image - lm.image);
        let sigma2 = c.pixel_sigma_px * c.pixel_sigma_px;
        let image_cov = SMatrix::<f64, M, M>::identity() * sigma2 + lm.cov;
        let mut r = lm.j_inv * image_cov * lm.j_inv.transpose();
        if c.offset_noise {
            r += Matrix2::identity() * (c.offset_rel * residual.norm()).powi(2);
        }
        (residual, r)
    }

    /// The homography's plane position of a far sighting `image`, registered to the odometry
    /// at the newest robot frame, and its covariance; `None` while the homography is off,
    /// not yet learnt, or the image is not two-dimensional.
    fn place_by_homography(
        &self,
        image: &SVector<f64, M>,
        by_jacobian: &Vector2<f64>,
    ) -> Option<(Vector2<f64>, Matrix2<f64>)> {
        let c = &self.config;
        let newest = self.landmarks.back()?;
        if !c.homography || M != 2 || self.homography.frames() < HOMOGRAPHY_FRAMES {
            return None;
        }
        let flat = |v: &SVector<f64, M>| Vector2::new(v[0], v[1]);
        let at = self.homography.unproject(&flat(image))?;
        let registration = newest.at - self.homography.unproject(&flat(&newest.image))?;
        let z = at + registration;
        let d = (z - newest.at).norm();
        // A homography learnt from too few or too collinear frames can put a point anywhere:
        // it may correct the Jacobian's mapping, not replace it.
        if (z - by_jacobian).norm() > HOMOGRAPHY_MAX_CORRECTION * (by_jacobian - newest.at).norm() {
            return None;
        }
        let sigma2 = c.pixel_sigma_px * c.pixel_sigma_px;
        let image_cov = SMatrix::<f64, M, M>::identity() * sigma2 + newest.cov;
        let r = newest.j_inv * image_cov * newest.j_inv.transpose()
            + Matrix2::identity() * (c.homography_rel * d).powi(2);
        (crate::all_finite(&z) && crate::all_finite(&r)).then_some((z, r))
    }

    /// Takes a frame: the robot's `landmark` (when the robot was seen and Ĵ is known) and the
    /// target's `image` with the forecast `horizon` the controller needs (ticks from the frame
    /// to the tick after now).
    pub fn observe(
        &mut self,
        landmark: Option<Landmark<M>>,
        target: Option<(u64, SVector<f64, M>, u64)>,
    ) {
        let mut dirty = false;
        let far = self.config.remap_above_mm;
        if let Some(lm) = landmark.filter(|lm| {
            crate::all_finite(&lm.at)
                && crate::all_finite(&lm.image)
                && crate::all_finite(&lm.j_inv)
        }) {
            if self.landmarks.len() == MEMORY {
                self.landmarks.pop_front();
            }
            self.landmarks.push_back(lm);
            if M == 2 && self.config.homography {
                self.homography
                    .update(&lm.at, &Vector2::new(lm.image[0], lm.image[1]));
            }
            // Far sightings: mapped again against this frame of the robot if it is much
            // nearer, else by the homography as it now stands.
            let remap = self.config.remap;
            for i in (0..self.sightings.len()).filter(|_| remap) {
                let old = self.sightings[i];
                if old.residual.norm() <= far || old.seq > lm.seq {
                    continue;
                }
                let (residual, r) = self.map(&lm, &old.image);
                let nearer = residual.norm() < REMAP_GAIN * old.residual.norm();
                let (anchor, residual) = if nearer {
                    (lm.at, residual)
                } else {
                    (old.anchor, old.residual)
                };
                let placed = if residual.norm() <= far {
                    nearer.then_some((anchor + residual, r))
                } else {
                    self.place_by_homography(&old.image, &(anchor + residual))
                        .or(nearer.then_some((anchor + residual, r)))
                };
                if let Some((z, r)) = placed
                    && ((z - old.z).norm() > REMAP_MOVE_MM || residual != old.residual)
                {
                    self.sightings[i] = Sighting {
                        anchor,
                        residual,
                        z,
                        r,
                        ..old
                    };
                    dirty = true;
                }
            }
        }
        if let Some((seq, image, horizon)) = target
            && crate::all_finite(&image)
        {
            // The nearest robot frame (or, without remapping, the frame itself).
            let remap = self.config.remap;
            let best = self
                .landmarks
                .iter()
                .filter(|lm| if remap { lm.seq <= seq } else { lm.seq == seq })
                .map(|lm| (lm, (lm.j_inv * (image - lm.image)).norm()))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .map(|(lm, _)| (lm, self.map(lm, &image)));
            if let Some((lm, (residual, r))) = best {
                let velocity = self
                    .sightings
                    .back()
                    .filter(|prev| {
                        self.config.image_velocity && prev.seq < seq && residual.norm() > far
                    })
                    .map(|prev| {
                        let dt = (seq - prev.seq) as f64;
                        let v = lm.j_inv * (image - prev.image) / dt;
                        let sigma2 = self.config.pixel_sigma_px.powi(2) * 2.0 / (dt * dt);
                        let r = lm.j_inv * lm.j_inv.transpose() * sigma2
                            + Matrix2::identity() * (self.config.velocity_rel * v.norm()).powi(2);
                        (v, r)
                    });
                let (z, r) = if residual.norm() > far {
                    self.place_by_homography(&image, &(lm.at + residual))
                        .unwrap_or((lm.at + residual, r))
                } else {
                    (lm.at + residual, r)
                };
                let sighting = Sighting {
                    seq,
                    image,
                    horizon,
                    anchor: lm.at,
                    residual,
                    z,
                    r,
                    velocity,
                };
                if self.sightings.back().is_none_or(|s| s.seq < seq) {
                    if self.sightings.len() == MEMORY {
                        self.sightings.pop_front();
                    }
                    self.sightings.push_back(sighting);
                    if !dirty {
                        self.feed(&sighting);
                    }
                }
            }
        }
        if dirty {
            self.replays += 1;
            self.bank.reset();
            for i in 0..self.sightings.len() {
                let s = self.sightings[i];
                self.feed(&s);
            }
        }
    }

    /// One sighting into the bank: its position, then its image velocity if it has one.
    fn feed(&mut self, s: &Sighting<M>) {
        self.bank.observe(s.seq, &s.z, &s.r, s.horizon);
        if let Some((v, r)) = &s.velocity {
            self.bank.observe_velocity(v, r);
        }
    }

    /// The target's predicted plane position at `tick` and its motion over the tick after.
    pub fn predict(&self, tick: u64) -> Option<(Vector2<f64>, Vector2<f64>)> {
        self.bank.predict(tick)
    }
}

/// A far sighting is mapped again against a newer robot frame when that shrinks its residual
/// offset below this fraction.
const REMAP_GAIN: f64 = 0.7;

/// A remapped sighting that moved less than this (mm) does not run the bank again.
const REMAP_MOVE_MM: f64 = 0.2;

/// The most a homography may move a far sighting from where the robot's Jacobian maps it, as
/// a fraction of the offset (a Jacobian from elsewhere is off by some 10 %).
const HOMOGRAPHY_MAX_CORRECTION: f64 = 0.3;

/// Robot frames the homography needs before it maps anything.
const HOMOGRAPHY_FRAMES: u32 = 6;

/// The least-squares inverse (ĴᵀĴ)⁻¹Ĵᵀ of a Jacobian that has full column rank (σ_min at
/// least 10⁻⁶ × σ_max); `None` otherwise.
pub fn left_inverse<const M: usize, const N: usize>(
    j: &SMatrix<f64, M, N>,
) -> Option<SMatrix<f64, N, M>> {
    let jtj = j.transpose() * j;
    let lo = crate::linalg::min_symmetric_eigenvalue(&jtj);
    let hi = -crate::linalg::min_symmetric_eigenvalue(&(-jtj));
    if !(hi > 0.0 && lo > 1e-12 * hi) {
        return None;
    }
    jtj.try_inverse()
        .map(|inv| inv * j.transpose())
        .filter(crate::all_finite)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix2, Vector2};

    #[test]
    fn model_sets_parse_from_lists_and_refuse_an_empty_one() {
        #[derive(Deserialize)]
        struct T {
            models: ModelSet,
        }
        let t: T = toml::from_str(r#"models = ["coordinated_turn"]"#).unwrap();
        assert_eq!(
            t.models.models().collect::<Vec<_>>(),
            [MotionModel::CoordinatedTurn]
        );
        assert!(toml::from_str::<T>("models = []").is_err());
        assert!(toml::from_str::<T>(r#"models = ["spline"]"#).is_err());
    }

    #[test]
    fn the_robot_filter_averages_noise_along_the_odometry() {
        // A linear camera: f = J p. Observations alternate ±0.5 px around the truth; the
        // filter's error falls well below the observations' while the robot moves.
        let j = Matrix2::new(0.4, 0.05, -0.03, 0.45);
        let mut filter = RobotImageFilter::<2, 2>::default();
        for s in 0..40u64 {
            let p = Vector2::new(10.0 * s as f64, 3.0 * s as f64);
            let sign = if s % 2 == 0 { 1.0 } else { -1.0 };
            let z = j * p + Vector2::new(0.5, -0.5) * sign;
            filter.observe(s, Some(&z), Some(p), Some(&j), 0.5, 0.0);
        }
        let (seq, f, cov) = filter.state().unwrap();
        let truth = j * Vector2::new(390.0, 117.0);
        assert_eq!(seq, 39);
        assert!((f - truth).norm() < 0.1, "{f} vs {truth}");
        assert!(cov[(0, 0)] < 0.05);
    }

    /// A perspective-like image map whose Jacobian shrinks with y (px per mm), and its
    /// Jacobian.
    fn image_of(p: &Vector2<f64>) -> Vector2<f64> {
        let w = 1.0 + 3e-4 * p.y;
        Vector2::new(0.42 * p.x + 0.09 * p.y, 0.09 * p.x - 0.42 * p.y) / w
    }

    fn jacobian_at(p: &Vector2<f64>) -> Matrix2<f64> {
        let d = 1e-3;
        Matrix2::from_columns(&[
            (image_of(&(p + Vector2::x() * d)) - image_of(&(p - Vector2::x() * d))) / (2.0 * d),
            (image_of(&(p + Vector2::y() * d)) - image_of(&(p - Vector2::y() * d))) / (2.0 * d),
        ])
    }

    fn landmark(seq: u64, at: Vector2<f64>) -> Landmark<2> {
        Landmark {
            seq,
            at,
            image: image_of(&at),
            cov: Matrix2::identity() * 0.01,
            j_inv: jacobian_at(&at).try_inverse().unwrap(),
        }
    }

    #[test]
    fn a_far_sighting_is_mapped_again_once_the_robot_was_near_where_it_was() {
        // The target stands at (60, 400); the robot drives there from the origin. The first
        // sighting, 400 mm off, is mapped by the Jacobian at the origin: millimetres off. Once
        // the robot has stood near it, it is mapped against that frame: exact.
        let target = Vector2::new(60.0, 400.0);
        let run = |remap: bool| {
            let mut t = PlaneTarget::<2>::new(TrackingConfig {
                remap,
                homography: false,
                image_velocity: false,
                models: ModelSet::try_from(vec![MotionModel::ConstantVelocity]).unwrap(),
                ..TrackingConfig::default()
            });
            let mut first = Vec::new();
            for k in 0..12u64 {
                let robot = target * (k as f64 / 10.0).min(1.0) + Vector2::new(0.0, -2.0);
                t.observe(Some(landmark(k, robot)), Some((k, image_of(&target), 3)));
                first.push(
                    t.sightings()
                        .next()
                        .map(|(_, z)| (z - target).norm())
                        .unwrap(),
                );
            }
            (first, t.replays(), t.predict(14).unwrap().0)
        };
        let (first, replays, predicted) = run(true);
        assert!(
            first[0] > 5.0,
            "mapped from 400 mm away: {} mm off",
            first[0]
        );
        assert!(
            first[11] < 0.1,
            "mapped again from 2 mm away: {} mm off",
            first[11]
        );
        assert!(replays > 0);
        assert!((predicted - target).norm() < 0.5, "{predicted}");
        let (first, replays, _) = run(false);
        assert!(first[11] > 5.0, "never mapped again: {} mm off", first[11]);
        assert_eq!(replays, 0);
    }

    #[test]
    fn the_left_inverse_inverts_and_refuses_a_rank_deficient_jacobian() {
        let j = Matrix2::new(0.4, 0.05, -0.03, 0.45);
        let inv = left_inverse(&j).unwrap();
        assert!((inv * j - Matrix2::identity()).norm() < 1e-12);
        assert!(left_inverse(&Matrix2::new(1.0, 2.0, 2.0, 4.0)).is_none());
        assert!(left_inverse(&Matrix2::zeros()).is_none());
    }
}
