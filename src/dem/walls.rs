//! Rigid walls: planes (bottom, top platen, box sides) and the inside of a vertical cylinder
//! (the oedometer ring). A sphere–wall contact uses the same force law as a sphere pair, with
//! `R* = r`, `m* = m` and the wall's material; the ring is treated as locally flat.

use crate::dem::contact::law::{ContactForce, ContactHistory, ContactKinematics, ContactLaw};
use crate::dem::materials::PairParameters;
use crate::math::DVec3;

/// Shape of a wall.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum WallShape {
    /// Infinite plane through `point` with unit `normal` pointing into the granular domain.
    Plane {
        /// A point on the plane, m.
        point: DVec3,
        /// Unit normal pointing towards the particles.
        normal: DVec3,
    },
    /// Inside of an infinite cylinder with vertical (z) axis through `(center_x, center_y)`.
    CylinderInside {
        /// Axis x coordinate, m.
        center_x: f64,
        /// Axis y coordinate, m.
        center_y: f64,
        /// Inner radius, m.
        radius: f64,
    },
}

/// A rigid wall that may translate.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct Wall {
    /// Short name used in reports ("bottom", "top", "ring", ...).
    pub name: String,
    /// Geometry.
    pub shape: WallShape,
    /// Translational velocity, m/s (the servo sets the platen's).
    pub velocity: DVec3,
    /// Contact parameters of grain–this-wall pairs.
    pub params: PairParameters,
}

impl Wall {
    /// A plane at rest through `point` (m) with unit `normal` pointing towards the particles.
    pub fn plane(name: &str, point: DVec3, normal: DVec3, params: PairParameters) -> Wall {
        Wall {
            name: name.into(),
            shape: WallShape::Plane { point, normal },
            velocity: DVec3::ZERO,
            params,
        }
    }

    /// Moves the wall by `velocity · dt`.
    pub fn advance(&mut self, dt: f64) {
        if let WallShape::Plane { point, .. } = &mut self.shape {
            *point += self.velocity * dt;
        }
        if let WallShape::CylinderInside {
            center_x, center_y, ..
        } = &mut self.shape
        {
            *center_x += self.velocity.x * dt;
            *center_y += self.velocity.y * dt;
        }
    }

    /// Unit normal (into the domain) at the point nearest to `x` and the signed distance, m.
    #[inline]
    pub fn normal_and_distance(&self, x: DVec3) -> (DVec3, f64) {
        match self.shape {
            WallShape::Plane { point, normal } => (normal, (x - point).dot(normal)),
            WallShape::CylinderInside {
                center_x,
                center_y,
                radius,
            } => {
                let rho = DVec3::new(x.x - center_x, x.y - center_y, 0.0);
                let l = rho.length();
                let n = if l > 0.0 { -rho / l } else { DVec3::X };
                (n, radius - l)
            }
        }
    }
}

/// Force on a sphere (centre `x`, radius `r`, velocity `v`, spin `omega`, inertial mass `m`)
/// from wall `w`, updating the contact history. Returns the force result and the branch vector
/// from the centre to the contact point (m), or `None` when not touching (history reset).
#[inline]
#[allow(clippy::too_many_arguments)]
pub fn wall_force(
    w: &Wall,
    x: DVec3,
    r: f64,
    v: DVec3,
    omega: DVec3,
    m: f64,
    h: &mut ContactHistory,
    dt: f64,
) -> Option<(ContactForce, DVec3)> {
    let (n, dist) = w.normal_and_distance(x);
    let overlap = r - dist;
    if overlap <= 0.0 {
        *h = ContactHistory::default();
        return None;
    }
    let law = ContactLaw::new(&w.params);
    Some(wall_contact(w, &law, n, overlap, r, v, omega, m, h, dt))
}

/// The force of a contact with wall `w` that overlaps the sphere by `overlap` (> 0, m) along the
/// wall normal `n` at the sphere, with `law` built from `w.params` (once per step, not per
/// contact). Arguments and result as in [`wall_force`].
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub fn wall_contact(
    w: &Wall,
    law: &ContactLaw,
    n: DVec3,
    overlap: f64,
    r: f64,
    v: DVec3,
    omega: DVec3,
    m: f64,
    h: &mut ContactHistory,
    dt: f64,
) -> (ContactForce, DVec3) {
    let branch = -n * (r - 0.5 * overlap);
    let kin = ContactKinematics {
        normal: n,
        overlap,
        rel_vel: v + omega.cross(branch) - w.velocity,
        rel_omega: omega,
        r_eff: r,
        m_eff: m,
        reference_force_cap: 0.0,
    };
    (law.force(&kin, h, dt), branch)
}
