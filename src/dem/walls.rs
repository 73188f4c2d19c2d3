//! Rigid walls: planes (bottom, top platen, box sides) and the inside of a vertical cylinder
//! (the oedometer ring). A sphere–wall contact uses the same force law as a sphere pair, with
//! `R* = r`, `m* = m` and the wall's material; the ring is treated as locally flat.

use crate::dem::contact::law::{ContactForce, ContactHistory, ContactKinematics, ContactLaw};
use crate::dem::materials::PairParameters;
use crate::dem::particles::ParticleSet;
use crate::math::DVec3;
use rayon::prelude::*;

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

impl WallShape {
    /// Farthest any point of the surface has moved since it was `before`, m (infinite when the
    /// kind of shape or the orientation of a plane changed).
    pub fn displacement_since(&self, before: &WallShape) -> f64 {
        match (*self, *before) {
            (
                WallShape::Plane { point, normal },
                WallShape::Plane {
                    point: p0,
                    normal: n0,
                },
            ) if normal == n0 => (point - p0).dot(normal).abs(),
            (
                WallShape::CylinderInside {
                    center_x,
                    center_y,
                    radius,
                },
                WallShape::CylinderInside {
                    center_x: x0,
                    center_y: y0,
                    radius: r0,
                },
            ) => (center_x - x0).hypot(center_y - y0) + (radius - r0).abs(),
            _ => f64::INFINITY,
        }
    }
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

    /// Unit normal (into the domain) and overlap (m) of a sphere (centre `x`, radius `r`, m)
    /// that touches the wall, or `None` when it does not.
    #[inline]
    pub fn touching(&self, x: DVec3, r: f64) -> Option<(DVec3, f64)> {
        if self.clear_of(x, r) {
            return None;
        }
        let (normal, dist) = self.normal_and_distance(x);
        let overlap = r - dist;
        if overlap <= 0.0 {
            None
        } else {
            Some((normal, overlap))
        }
    }

    /// True when a sphere (centre `x`, radius `r`, m) surely does not touch the wall: a test
    /// cheaper than [`Wall::normal_and_distance`] (no root, no division) for the many grains far
    /// from the ring, and never true of a sphere that overlaps it. Planes answer false: their
    /// distance is as cheap as any test.
    #[inline]
    fn clear_of(&self, x: DVec3, r: f64) -> bool {
        match self.shape {
            WallShape::Plane { .. } => false,
            WallShape::CylinderInside {
                center_x,
                center_y,
                radius,
            } => {
                let inner = radius - r;
                let (dx, dy) = (x.x - center_x, x.y - center_y);
                // The margin (1e-9 relative) keeps spheres within rounding of the ring for the
                // exact test.
                inner > 0.0 && dx * dx + dy * dy < inner * inner * (1.0 - 1e-9)
            }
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
    let Some((n, overlap)) = w.touching(x, r) else {
        *h = ContactHistory::default();
        return None;
    };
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
    };
    (law.force(&kin, h, dt), branch)
}

/// The particle–wall pairs that may touch, per chunk of particles: those within the Verlet
/// skin of each other at the last pair-list rebuild, so the gather tests a few walls of a few
/// particles instead of every wall of every particle. Derived (never saved): rebuilt with the
/// pair list, when a wall has moved more than the half skin since, and when missing.
#[derive(Clone, Debug, Default)]
pub struct WallCandidates {
    /// Per chunk, `(particle, wall)` sorted by particle, then wall.
    lists: Vec<Vec<(u32, u8)>>,
    /// The walls' shapes when the lists were made.
    shapes: Vec<WallShape>,
}

impl WallCandidates {
    /// Lists the pairs of a particle (centre `pos`, radius `radius`, m) and a wall closer than
    /// `r + skin`, per chunk of `chunk` particles. With `pos` the positions of the last pair-list
    /// rebuild, the list holds every pair that touches until the particles have moved, and the
    /// walls moved, by half the skin (less half the radius growth allowed between rebuilds).
    pub fn build(
        &mut self,
        pos: &[DVec3],
        radius: &[f64],
        walls: &[Wall],
        skin: f64,
        chunk: usize,
    ) {
        self.shapes = walls.iter().map(|w| w.shape).collect();
        self.lists = pos
            .par_chunks(chunk)
            .zip(radius.par_chunks(chunk))
            .enumerate()
            .map(|(c, (x, r))| {
                let mut list = Vec::new();
                for (k, (&x, &r)) in x.iter().zip(r).enumerate() {
                    for (wi, w) in walls.iter().enumerate() {
                        if w.normal_and_distance(x).1 < r + skin {
                            list.push(((c * chunk + k) as u32, wi as u8));
                        }
                    }
                }
                list
            })
            .collect();
    }

    /// True when the lists must be made again for `n` particles in chunks of `chunk`: missing,
    /// made for other walls, or some wall has moved more than `half` (m) since.
    pub fn stale(&self, walls: &[Wall], n: usize, chunk: usize, half: f64) -> bool {
        self.lists.len() != n.div_ceil(chunk)
            || self.shapes.len() != walls.len()
            || walls.iter().zip(&self.shapes).any(|(w, s)| {
                let d = w.shape.displacement_since(s);
                d > half || d.is_nan()
            })
    }

    /// True when one of `moved` (particle indices) is within `margin` (m) of a wall it is no
    /// candidate of, where it is now (for particles that have moved more than half the skin
    /// since the positions the lists were made from; `chunk` as at [`WallCandidates::build`]).
    pub fn misses(
        &self,
        moved: &[u32],
        particles: &ParticleSet,
        walls: &[Wall],
        margin: f64,
        chunk: usize,
    ) -> bool {
        moved.iter().any(|&p| {
            let (x, r) = (particles.pos[p as usize], particles.radius[p as usize]);
            let listed = self.chunk(p as usize / chunk);
            walls.iter().enumerate().any(|(w, wall)| {
                wall.normal_and_distance(x).1 < r + margin
                    && listed.binary_search(&(p, w as u8)).is_err()
            })
        })
    }

    /// The pairs of chunk `c`.
    pub fn chunk(&self, c: usize) -> &[(u32, u8)] {
        self.lists.get(c).map_or(&[], Vec::as_slice)
    }
}

/// One particle–wall contact: its particle (index), wall, history and last force.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct WallContact {
    /// Particle index.
    pub particle: u32,
    /// Wall index.
    pub wall: u8,
    /// Contact history.
    pub history: ContactHistory,
    /// Force of the wall on the particle in the last step, N.
    pub force: DVec3,
}

/// The particle–wall contacts of a world, sparse: only touching pairs are stored. They are kept
/// in one list per chunk of `chunk` particles (the gather's work unit, so each chunk rewrites
/// its own list in parallel), sorted by particle, then wall.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct WallContacts {
    chunk: usize,
    lists: Vec<Vec<WallContact>>,
    /// Second buffer per chunk, swapped with `lists` every step (no allocation in the loop).
    #[serde(skip)]
    spare: Vec<Vec<WallContact>>,
}

impl WallContacts {
    /// No contacts, for chunks of `chunk` particles.
    pub fn new(chunk: usize) -> Self {
        WallContacts {
            chunk,
            ..Default::default()
        }
    }

    /// The contacts of particle `k`, by wall.
    pub fn of(&self, k: usize) -> &[WallContact] {
        let Some(list) = self.lists.get(k / self.chunk) else {
            return &[];
        };
        let a = list.partition_point(|c| (c.particle as usize) < k);
        let b = a + list[a..].partition_point(|c| c.particle as usize == k);
        &list[a..b]
    }

    /// Force of wall `wall` on particle `k` in the last step, N (zero when they do not touch).
    pub fn force(&self, k: usize, wall: usize) -> DVec3 {
        self.of(k)
            .iter()
            .find(|c| c.wall as usize == wall)
            .map_or(DVec3::ZERO, |c| c.force)
    }

    /// Every contact, by particle, then wall.
    pub fn iter(&self) -> impl Iterator<Item = &WallContact> {
        self.lists.iter().flatten()
    }

    /// Number of contacts.
    pub fn len(&self) -> usize {
        self.lists.iter().map(Vec::len).sum()
    }

    /// True when no particle touches a wall.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Redistributes the contacts over the chunks of `n` particles after the particles were
    /// renumbered: `new_index[i]` is particle `i`'s new index, `None` when it was removed.
    pub fn renumber(&mut self, new_index: &[Option<u32>], n: usize) {
        let mut all: Vec<WallContact> = self
            .iter()
            .filter_map(|c| {
                let k = (*new_index.get(c.particle as usize)?)?;
                Some(WallContact { particle: k, ..*c })
            })
            .collect();
        all.sort_by_key(|c| (c.particle, c.wall));
        self.lists = vec![Vec::new(); n.div_ceil(self.chunk)];
        for c in all {
            self.lists[c.particle as usize / self.chunk].push(c);
        }
        self.spare = vec![Vec::new(); self.lists.len()];
    }

    /// The old list and an empty new one of each chunk of `n` particles, in chunk order, for a
    /// stage that rewrites them all (in parallel: each chunk's pair is its own); call
    /// [`WallContacts::swap`] after it.
    pub fn buffers(
        &mut self,
        n: usize,
    ) -> impl Iterator<Item = (&[WallContact], &mut Vec<WallContact>)> {
        let chunks = n.div_ceil(self.chunk);
        if self.lists.len() != chunks {
            // The particle count changed without a renumbering: drop contacts past the end.
            let top = self
                .iter()
                .map(|c| c.particle as usize + 1)
                .max()
                .unwrap_or(0);
            let keep: Vec<Option<u32>> = (0..top).map(|i| (i < n).then_some(i as u32)).collect();
            self.renumber(&keep, n);
        }
        self.spare.resize_with(chunks, Vec::new);
        self.spare.iter_mut().for_each(Vec::clear);
        self.lists
            .iter()
            .map(Vec::as_slice)
            .zip(self.spare.iter_mut())
    }

    /// Makes the lists written through [`WallContacts::buffers`] current.
    pub fn swap(&mut self) {
        std::mem::swap(&mut self.lists, &mut self.spare);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::materials::{ContactModel, Material};
    use rand::{RngExt, SeedableRng};

    #[test]
    fn displacement_is_the_farthest_any_point_moved() {
        let plane = |z: f64, n: DVec3| WallShape::Plane {
            point: DVec3::new(3.0, -1.0, z),
            normal: n,
        };
        let ring = |x: f64, r: f64| WallShape::CylinderInside {
            center_x: x,
            center_y: 0.0,
            radius: r,
        };
        // Along the normal only: sliding in its own plane moves no point of a plane.
        let moved = WallShape::Plane {
            point: DVec3::new(5.0, 2.0, -0.25),
            normal: DVec3::Z,
        };
        assert_eq!(moved.displacement_since(&plane(0.0, DVec3::Z)), 0.25);
        assert_eq!(
            plane(0.0, DVec3::X).displacement_since(&plane(0.0, DVec3::Z)),
            f64::INFINITY
        );
        assert_eq!(ring(0.5, 2.25).displacement_since(&ring(0.0, 2.0)), 0.75);
        assert_eq!(
            ring(0.0, 2.0).displacement_since(&plane(0.0, DVec3::Z)),
            f64::INFINITY
        );
    }

    #[test]
    fn clear_of_the_ring_only_when_apart() {
        let m = Material {
            youngs_modulus_pa: 7e10,
            poisson_ratio: 0.3,
        };
        let params = PairParameters::new(ContactModel::HertzMindlin, &m, &m, 0.5, 0.5, 0.0);
        let ring = Wall {
            name: "ring".into(),
            shape: WallShape::CylinderInside {
                center_x: 1e-3,
                center_y: -2e-3,
                radius: 5e-3,
            },
            velocity: DVec3::ZERO,
            params,
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let touching = (0..200_000)
            .filter(|&k| {
                let r = rng.random_range(1e-5..1e-3);
                // Half of the spheres within a few rounding steps of touching the ring.
                let rho = if k % 2 == 0 {
                    rng.random_range(0.0..5e-3)
                } else {
                    (5e-3 - r) * (1.0 + rng.random_range(-1e-12..1e-12))
                };
                let a = rng.random_range(0.0..std::f64::consts::TAU);
                let x = DVec3::new(1e-3 + rho * a.cos(), -2e-3 + rho * a.sin(), 0.3);
                let overlaps = r - ring.normal_and_distance(x).1 > 0.0;
                assert!(!(overlaps && ring.clear_of(x, r)), "sphere {k} overlaps");
                // It saves work: every sphere clear of the ring by more than the margin passes.
                if 5e-3 - r - rho > 1e-8 * 5e-3 {
                    assert!(ring.clear_of(x, r), "sphere {k} is clear");
                }
                overlaps
            })
            .count();
        assert!(touching > 1_000, "{touching} touching");
        let floor = Wall::plane("bottom", DVec3::ZERO, DVec3::Z, params);
        assert!(!floor.clear_of(DVec3::new(0.0, 0.0, 1.0), 1e-3));
    }
}
