//! Particle–particle contacts: the Verlet pair list, its per-pair history and results, and the
//! pair force stage. History is keyed by the particles' stable ids, so it survives list
//! rebuilds, reordering, and the removal and insertion of particles.

pub mod detection;
pub mod law;

use crate::dem::materials::{PairParameters, effective_mass, effective_radius};
use crate::dem::particles::{ParticleHandle, ParticleSet};
use crate::math::DVec3;
use law::{ContactForce, ContactHistory, ContactKinematics, contact_force};
use rayon::prelude::*;

/// Pairs per parallel work unit of the force stage; fixed so sums never depend on threads.
pub const PAIR_CHUNK: usize = 2048;

/// Sums over the pairs of one step (elastic energy is a state, dissipations are increments).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PairTotals {
    /// Elastic energy stored in particle–particle contacts, J.
    pub elastic_j: f64,
    /// Friction (sliding and rolling) dissipation in this step, J.
    pub friction_j: f64,
    /// Viscous dissipation in this step, J.
    pub viscous_j: f64,
    /// Work of the tangential stiffness change in this step, J (see `ContactForce::stiffening_work`).
    pub stiffening_j: f64,
    /// Energy released by decaying reference overlaps in this step, J.
    pub reference_j: f64,
    /// Sum of contact force magnitudes, N.
    pub force_sum_n: f64,
    /// Force-carrying pairs, not counting those whose reference overlap is still decaying.
    pub touching: usize,
}

impl PairTotals {
    fn add(&mut self, o: &PairTotals) {
        self.elastic_j += o.elastic_j;
        self.friction_j += o.friction_j;
        self.viscous_j += o.viscous_j;
        self.stiffening_j += o.stiffening_j;
        self.reference_j += o.reference_j;
        self.force_sum_n += o.force_sum_n;
        self.touching += o.touching;
    }
}

/// The Verlet list of candidate pairs and everything stored per pair (struct of arrays).
#[derive(Clone, Debug, Default)]
pub struct ContactSet {
    /// First particle index of each pair (`i < j`).
    pub i: Vec<u32>,
    /// Second particle index of each pair.
    pub j: Vec<u32>,
    /// History of each pair.
    pub history: Vec<ContactHistory>,
    /// Force on particle `i` from `j` in the last step, N.
    pub force: Vec<DVec3>,
    /// Torque on `i`, N m.
    pub torque_i: Vec<DVec3>,
    /// Torque on `j`, N m.
    pub torque_j: Vec<DVec3>,
    /// Normal force magnitude in the last step, N (0 when not touching).
    pub normal_force: Vec<f64>,
    /// Per particle: start of its entries in `adjacency` (CSR, length N+1).
    pub adjacency_start: Vec<u32>,
    /// Pair indices per particle in pair order; the top bit set means the particle is `j`.
    pub adjacency: Vec<u32>,
    /// Positions at the last rebuild, m.
    pub reference_pos: Vec<DVec3>,
    /// Verlet skin, m.
    pub skin: f64,
    /// Number of rebuilds so far.
    pub rebuilds: u64,
    /// Histories to give to pairs (keyed by the two ids, smaller first) at the next rebuild:
    /// the reference overlaps of newborn fragments.
    pub seeded: Vec<((ParticleHandle, ParticleHandle), ContactHistory)>,
    /// Part of the skin reserved for radius growth (m): the displacement criterion uses the
    /// rest, so a caller that grows radii by at most `growth_allowance / 2` between forced
    /// rebuilds misses no pair.
    pub growth_allowance: f64,
    totals: Vec<PairTotals>,
}

const J_BIT: u32 = 1 << 31;

impl ContactSet {
    /// An empty list with the given skin (m).
    pub fn new(skin: f64) -> Self {
        ContactSet {
            skin,
            ..Default::default()
        }
    }

    /// True when some particle has moved more than half the skin since the last rebuild,
    /// or the particle count changed.
    pub fn needs_rebuild(&self, pos: &[DVec3]) -> bool {
        if self.reference_pos.len() != pos.len() {
            return true;
        }
        let half = 0.5 * (self.skin - self.growth_allowance);
        let lim = half * half;
        pos.par_iter()
            .zip(self.reference_pos.par_iter())
            .any(|(a, b)| (*a - *b).length_squared() > lim)
    }

    /// Rebuilds the pair list from the current positions, carrying over the history of every
    /// pair that survives (matched by the particles' stable ids).
    pub fn rebuild(&mut self, particles: &ParticleSet, old_ids: &[ParticleHandle]) {
        // Old histories worth keeping, keyed by ids.
        let mut kept: Vec<((ParticleHandle, ParticleHandle), ContactHistory)> = self
            .i
            .iter()
            .zip(&self.j)
            .zip(&self.history)
            .filter(|(_, h)| **h != ContactHistory::default())
            .map(|((&a, &b), h)| {
                let (ia, ib) = (old_ids[a as usize], old_ids[b as usize]);
                ((ia.min(ib), ia.max(ib)), *h)
            })
            .collect();
        kept.append(&mut self.seeded);
        kept.par_sort_by_key(|e| e.0);
        kept.dedup_by_key(|e| e.0);

        let pairs = detection::find_pairs(&particles.pos, &particles.radius, self.skin);
        let ids = &particles.id;
        self.history = pairs
            .par_iter()
            .map(|&(a, b)| {
                let (ia, ib) = (ids[a as usize], ids[b as usize]);
                let key = (ia.min(ib), ia.max(ib));
                kept.binary_search_by_key(&key, |e| e.0)
                    .map(|k| kept[k].1)
                    .unwrap_or_default()
            })
            .collect();
        self.i = pairs.iter().map(|p| p.0).collect();
        self.j = pairs.iter().map(|p| p.1).collect();
        let np = pairs.len();
        self.force = vec![DVec3::ZERO; np];
        self.torque_i = vec![DVec3::ZERO; np];
        self.torque_j = vec![DVec3::ZERO; np];
        self.normal_force = vec![0.0; np];

        let n = particles.len();
        let mut start = vec![0u32; n + 1];
        for (&a, &b) in self.i.iter().zip(&self.j) {
            start[a as usize + 1] += 1;
            start[b as usize + 1] += 1;
        }
        for k in 0..n {
            start[k + 1] += start[k];
        }
        let mut fill = start.clone();
        let mut adj = vec![0u32; 2 * np];
        for (p, (&a, &b)) in self.i.iter().zip(&self.j).enumerate() {
            adj[fill[a as usize] as usize] = p as u32;
            fill[a as usize] += 1;
            adj[fill[b as usize] as usize] = p as u32 | J_BIT;
            fill[b as usize] += 1;
        }
        self.adjacency_start = start;
        self.adjacency = adj;
        self.reference_pos = particles.pos.clone();
        self.totals = vec![PairTotals::default(); np.div_ceil(PAIR_CHUNK)];
        self.rebuilds += 1;
    }

    /// Makes the next [`ContactSet::needs_rebuild`] answer yes.
    pub fn invalidate(&mut self) {
        self.reference_pos.clear();
    }

    /// Number of candidate pairs.
    pub fn len(&self) -> usize {
        self.i.len()
    }

    /// True when there are no candidate pairs.
    pub fn is_empty(&self) -> bool {
        self.i.is_empty()
    }

    /// The pair force stage: evaluates every candidate pair, stores its force and torques,
    /// and returns the step's totals (summed in a fixed order). `reference_force_cap` (N) bounds
    /// the force that capped decaying reference overlaps may build.
    pub fn compute_forces(
        &mut self,
        p: &ParticleSet,
        params: &PairParameters,
        dt: f64,
        reference_force_cap: f64,
    ) -> PairTotals {
        let (pi, pj) = (&self.i, &self.j);
        self.history
            .par_chunks_mut(PAIR_CHUNK)
            .zip(self.force.par_chunks_mut(PAIR_CHUNK))
            .zip(self.torque_i.par_chunks_mut(PAIR_CHUNK))
            .zip(self.torque_j.par_chunks_mut(PAIR_CHUNK))
            .zip(self.normal_force.par_chunks_mut(PAIR_CHUNK))
            .zip(self.totals.par_iter_mut())
            .enumerate()
            .for_each(|(c, (((((hist, force), ti), tj), fnm), tot))| {
                let base = c * PAIR_CHUNK;
                let mut t = PairTotals::default();
                for k in 0..hist.len() {
                    let (a, b) = (pi[base + k] as usize, pj[base + k] as usize);
                    let (f, ca, cb) =
                        pair_force(p, a, b, params, &mut hist[k], dt, reference_force_cap);
                    force[k] = f.force;
                    ti[k] = ca.cross(f.force) + f.rolling_torque;
                    tj[k] = cb.cross(-f.force) - f.rolling_torque;
                    fnm[k] = f.normal_force;
                    t.reference_j += f.reference_work;
                    if f.normal_force > 0.0 || f.force != DVec3::ZERO {
                        // Contacts of fragments still being separated are not contacts yet.
                        t.touching += (hist[k].delta_ref == 0.0) as usize;
                        t.elastic_j += f.elastic_energy;
                        t.friction_j += f.friction_dissipation;
                        t.viscous_j += f.viscous_dissipation;
                        t.stiffening_j += f.stiffening_work;
                        t.force_sum_n += f.force.length();
                    }
                }
                *tot = t;
            });
        let mut sum = PairTotals::default();
        self.totals.iter().for_each(|t| sum.add(t));
        sum
    }

    /// Sums the pair forces and torques acting on particle `k`, in pair order.
    #[inline]
    pub fn gather(&self, k: usize) -> (DVec3, DVec3) {
        let (a, b) = (
            self.adjacency_start[k] as usize,
            self.adjacency_start[k + 1] as usize,
        );
        let mut f = DVec3::ZERO;
        let mut t = DVec3::ZERO;
        for &e in &self.adjacency[a..b] {
            let p = (e & !J_BIT) as usize;
            if e & J_BIT == 0 {
                f += self.force[p];
                t += self.torque_i[p];
            } else {
                f -= self.force[p];
                t += self.torque_j[p];
            }
        }
        (f, t)
    }

    /// Pair indices touching particle `k`, with `true` where `k` is the pair's second particle.
    pub fn pairs_of(&self, k: usize) -> impl Iterator<Item = (usize, bool)> + '_ {
        let (a, b) = (
            self.adjacency_start[k] as usize,
            self.adjacency_start[k + 1] as usize,
        );
        self.adjacency[a..b]
            .iter()
            .map(|&e| ((e & !J_BIT) as usize, e & J_BIT != 0))
    }
}

/// Geometry of a sphere pair: unit normal from `b` to `a`, overlap, and the branch vectors from
/// each centre to the contact point (the middle of the overlap), m.
#[inline]
pub fn pair_geometry(xa: DVec3, ra: f64, xb: DVec3, rb: f64) -> (DVec3, f64, DVec3, DVec3) {
    let d = xa - xb;
    let dist = d.length();
    let n = if dist > 0.0 { d / dist } else { DVec3::Z };
    let overlap = ra + rb - dist;
    (
        n,
        overlap,
        -n * (ra - 0.5 * overlap),
        n * (rb - 0.5 * overlap),
    )
}

/// Force law for pair (a, b): returns the force result and the two branch vectors.
#[inline]
fn pair_force(
    p: &ParticleSet,
    a: usize,
    b: usize,
    params: &PairParameters,
    h: &mut ContactHistory,
    dt: f64,
    reference_force_cap: f64,
) -> (ContactForce, DVec3, DVec3) {
    let (n, overlap, ca, cb) = pair_geometry(p.pos[a], p.radius[a], p.pos[b], p.radius[b]);
    if overlap <= 0.0 {
        *h = ContactHistory::default();
        return (ContactForce::default(), ca, cb);
    }
    let rel_vel = (p.vel[a] + p.omega[a].cross(ca)) - (p.vel[b] + p.omega[b].cross(cb));
    let kin = ContactKinematics {
        normal: n,
        overlap,
        rel_vel,
        rel_omega: p.omega[a] - p.omega[b],
        r_eff: effective_radius(p.radius[a], p.radius[b]),
        m_eff: effective_mass(p.inertial_mass[a], p.inertial_mass[b]),
        reference_force_cap,
    };
    (contact_force(params, &kin, h, dt), ca, cb)
}
