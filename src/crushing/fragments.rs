//! Fragment patterns (SCIENCE.md §5): where the fragments of a crushed sphere go and how big
//! they are, as pure geometry relative to the parent's centre. All patterns lie inside the
//! parent's envelope.

use crate::dem::walls::WallShape;
use crate::math::DVec3;
use std::f64::consts::PI;

/// Where the fragments of a crushed grain are placed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Placement {
    /// Inside the parent's envelope, as the pattern lays them out (McDowell & de Bono 2013):
    /// the release then opens all of their birth overlap by pushing the neighbours.
    Envelope,
    /// Spread out from the parent's centre into the room around it, turned towards where
    /// there is most (each fragment overlaps no body more than its parent did), as far as
    /// the siblings just touch; what overlap remains is released.
    #[default]
    Voids,
    /// Shrink and re-insert (after geoLAMMPS' `fix crushing`): the largest fragment stays at
    /// the parent's centre, shrunk until it touches nothing, and the rest of the parent's
    /// volume goes into the voids nearby as spheres that overlap nothing, halved by volume
    /// until they fit, down to the comminution limit; what still finds no room stays inside
    /// the envelope and is released. The fragment sizes are then not the pattern's.
    Reinsert,
}

/// A body a fragment may not press into further than its parent did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Obstacle {
    /// The body.
    pub shape: ObstacleShape,
    /// How far a fragment may overlap it, m: the parent's overlap with it (0 if apart).
    pub allowed_overlap: f64,
}

/// The shape of an [`Obstacle`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ObstacleShape {
    /// A sphere, centre and radius (m).
    Sphere(DVec3, f64),
    /// A wall.
    Wall(WallShape),
}

/// Directions tried by [`spread_into_voids`]: a Fibonacci lattice of the sphere.
const SPREAD_DIRECTIONS: usize = 48;

/// The fragments `frags` of a parent centred at `x` (m), spread from the centre by the
/// largest factor `λ ≥ 1` (on their offsets; the centre of mass stays) that no direction of
/// the pattern's first axis among the pattern's own and [`SPREAD_DIRECTIONS`] others makes
/// any fragment cross an obstacle on the way, up to the factor at which the siblings just
/// touch. Ties keep the pattern's own orientation. Fragments that do not overlap (or a
/// pattern with no axis) come back as they are.
pub fn spread_into_voids(frags: &[Fragment], x: DVec3, obstacles: &[Obstacle]) -> Vec<Fragment> {
    let Some(axis) = frags.first().map(|f| f.offset.normalize_or_zero()) else {
        return Vec::new();
    };
    let mut touch = f64::INFINITY;
    for (a, fa) in frags.iter().enumerate() {
        for fb in &frags[a + 1..] {
            let gap = (fa.offset - fb.offset).length();
            if gap > 0.0 {
                touch = touch.min((fa.radius + fb.radius) / gap);
            }
        }
    }
    if axis == DVec3::ZERO || touch.is_nan() || touch <= 1.0 {
        return frags.to_vec();
    }
    let turns = std::iter::once(glam::DQuat::IDENTITY).chain(
        fibonacci_sphere(SPREAD_DIRECTIONS)
            .into_iter()
            .map(|d| glam::DQuat::from_rotation_arc(axis, d)),
    );
    let mut best = (1.0, glam::DQuat::IDENTITY);
    for turn in turns {
        let lambda = frags
            .iter()
            .flat_map(|f| {
                obstacles
                    .iter()
                    .map(move |o| first_crossing(x, turn * f.offset, f.radius, o))
            })
            .fold(touch, f64::min);
        if lambda > best.0 * (1.0 + 1e-9) {
            best = (lambda, turn);
        }
    }
    let (lambda, turn) = best;
    frags
        .iter()
        .map(|f| Fragment {
            offset: turn * f.offset * lambda,
            radius: f.radius,
        })
        .collect()
}

/// Radii from the parent's centre, as fractions of its radius, at which [`reinsert`] looks for
/// room, nearest first.
const REINSERT_SHELLS: [f64; 7] = [0.6, 0.8, 1.0, 1.2, 1.4, 1.7, 2.0];

/// How far [`reinsert`] places fragments from the parent's centre, in parent radii: the farthest
/// shell plus the largest fragment (a pattern's fragments are at most 0.8 of the parent).
pub const REINSERT_REACH: f64 = 2.8;

/// Shrink and re-insert ([`Placement::Reinsert`]): the fragments `frags` of a parent of radius
/// `r` (m) centred at `x`, placed so that none overlaps an obstacle (their allowed overlaps
/// are not used) or another, where there is room. The largest stays at the centre, shrunk to
/// the room there; the rest of the volume (the other fragments and what the shrinking took)
/// goes, largest first, to the nearest point of [`REINSERT_SHELLS`] × 48 directions where it
/// fits, halved by volume while it does not and its radius stays at least `smallest_m`; what
/// then still does not fit stays inside the envelope, at the direction with most room, to be
/// released. The volume is kept exactly (the halves are `2^{-1/3}` of the radius).
pub fn reinsert(
    frags: &[Fragment],
    x: DVec3,
    r: f64,
    obstacles: &[Obstacle],
    smallest_m: f64,
) -> Vec<Fragment> {
    let Some(largest) = frags.iter().map(|f| f.radius).reduce(f64::max) else {
        return Vec::new();
    };
    let directions = fibonacci_sphere(SPREAD_DIRECTIONS);
    let mut placed: Vec<Fragment> = Vec::new();
    let room = |c: DVec3, placed: &[Fragment]| -> f64 {
        let others = placed
            .iter()
            .map(|f| (c - (x + f.offset)).length() - f.radius);
        obstacles
            .iter()
            .map(|o| clearance(c, o))
            .chain(others)
            .fold(f64::INFINITY, f64::min)
    };
    let central = largest.min(room(x, &placed)).max(0.0);
    let cube = |a: f64| a * a * a;
    let mut pool: Vec<f64> = frags.iter().map(|f| f.radius).collect();
    let at = pool.iter().position(|&q| q == largest).unwrap_or(0);
    pool.remove(at);
    if central > 0.0 {
        placed.push(Fragment {
            offset: DVec3::ZERO,
            radius: central,
        });
    }
    // What the shrinking took, as one sphere of that volume.
    if central < largest {
        pool.push((cube(largest) - cube(central)).cbrt());
    }
    while let Some(q) = pool.iter().copied().reduce(f64::max) {
        let at = pool.iter().position(|&p| p == q).unwrap_or(0);
        pool.remove(at);
        let spot = REINSERT_SHELLS.iter().find_map(|&shell| {
            directions
                .iter()
                .map(|&u| u * (shell * r))
                .filter(|&o| room(x + o, &placed) >= q)
                .max_by(|a, b| room(x + *a, &placed).total_cmp(&room(x + *b, &placed)))
        });
        match spot {
            Some(offset) => placed.push(Fragment { offset, radius: q }),
            None if q * 0.5f64.cbrt() >= smallest_m => pool.extend([q * 0.5f64.cbrt(); 2]),
            None => {
                // Inside the envelope, where the room is largest: it overlaps its siblings
                // (released) and no neighbour more than the parent did.
                let u = directions
                    .iter()
                    .copied()
                    .max_by(|a, b| {
                        let c = |u: DVec3| room(x + u * (r - q), &placed);
                        c(*a).total_cmp(&c(*b))
                    })
                    .unwrap_or(DVec3::X);
                placed.push(Fragment {
                    offset: u * (r - q),
                    radius: q,
                });
            }
        }
    }
    placed
}

/// The gap between a sphere centred at `c` and obstacle `o` (its surface, m): how large a
/// sphere there may be.
fn clearance(c: DVec3, o: &Obstacle) -> f64 {
    match o.shape {
        ObstacleShape::Sphere(q, rq) => (c - q).length() - rq,
        ObstacleShape::Wall(WallShape::Plane { point, normal }) => (c - point).dot(normal),
        ObstacleShape::Wall(WallShape::CylinderInside {
            center_x,
            center_y,
            radius,
        }) => radius - ((c.x - center_x).powi(2) + (c.y - center_y).powi(2)).sqrt(),
    }
}

/// `n` unit vectors spread evenly over the sphere (a Fibonacci lattice).
fn fibonacci_sphere(n: usize) -> Vec<DVec3> {
    let golden = PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|k| {
            let z = 1.0 - (2.0 * k as f64 + 1.0) / n as f64;
            let s = (1.0 - z * z).sqrt();
            let phi = golden * k as f64;
            DVec3::new(s * phi.cos(), s * phi.sin(), z)
        })
        .collect()
}

/// The first factor `λ ≥ 1` at which a fragment of radius `rf` at `x + λ b` overlaps obstacle
/// `o` by more than it may (infinite if never; 1 if it already does).
fn first_crossing(x: DVec3, b: DVec3, rf: f64, o: &Obstacle) -> f64 {
    // The first root past 1 of `|a + λ b|² − D²`, entering (`sign` +1: must stay outside
    // radius `D`) or leaving (−1: must stay inside).
    let quadratic = |a: DVec3, b: DVec3, d: f64, sign: f64| -> f64 {
        let (bb, ab, aa) = (b.dot(b), a.dot(b), a.dot(a) - d * d);
        if bb == 0.0 {
            return f64::INFINITY;
        }
        let disc = ab * ab - bb * aa;
        if sign > 0.0 {
            if aa < 0.0 || disc <= 0.0 {
                return if aa < 0.0 { 1.0 } else { f64::INFINITY };
            }
            let (lo, hi) = ((-ab - disc.sqrt()) / bb, (-ab + disc.sqrt()) / bb);
            if hi <= 1.0 {
                f64::INFINITY
            } else {
                lo.max(1.0)
            }
        } else {
            if aa > 0.0 {
                return 1.0;
            }
            ((-ab + disc.max(0.0).sqrt()) / bb).max(1.0)
        }
    };
    let allow = o.allowed_overlap.max(0.0);
    match o.shape {
        ObstacleShape::Sphere(c, r) => quadratic(x - c, b, rf + r - allow, 1.0),
        ObstacleShape::Wall(WallShape::Plane { point, normal }) => {
            let (d0, rate) = ((x - point).dot(normal), b.dot(normal));
            let need = rf - allow;
            if d0 + rate < need {
                1.0
            } else if rate >= 0.0 {
                f64::INFINITY
            } else {
                (need - d0) / rate
            }
        }
        ObstacleShape::Wall(WallShape::CylinderInside {
            center_x,
            center_y,
            radius,
        }) => {
            let flat = |v: DVec3| DVec3::new(v.x, v.y, 0.0);
            let a = flat(x) - DVec3::new(center_x, center_y, 0.0);
            quadratic(a, flat(b), radius - rf + allow, -1.0)
        }
    }
}

/// How a crushed sphere is replaced.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FragmentPattern {
    /// Two equal spheres of `d/2^{1/3}` along the minor principal direction (mass conserved).
    TwoSpheres,
    /// Four equal spheres of `d/4^{1/3}` on a regular tetrahedron, one vertex along the major
    /// principal direction, turned about it by a random angle (mass conserved).
    FourSpheres,
    /// Eight non-overlapping inscribed spheres: two of `d/2` along the minor principal
    /// direction and a ring of six of `d/3` in the plane between them (47.2 % of the mass; the
    /// rest is lost as fines).
    Apollonian,
}

/// One fragment: centre offset from the parent's centre (m) and radius (m).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fragment {
    /// Offset from the parent's centre, m.
    pub offset: DVec3,
    /// Radius, m.
    pub radius: f64,
}

impl FragmentPattern {
    /// Name as written in configs and tables.
    pub fn name(&self) -> &'static str {
        match self {
            FragmentPattern::TwoSpheres => "two-spheres",
            FragmentPattern::FourSpheres => "four-spheres",
            FragmentPattern::Apollonian => "apollonian",
        }
    }

    /// Fraction of the parent's volume the fragments hold.
    pub fn placed_volume_fraction(&self) -> f64 {
        match self {
            FragmentPattern::TwoSpheres | FragmentPattern::FourSpheres => 1.0,
            FragmentPattern::Apollonian => 2.0 / 8.0 + 6.0 / 27.0,
        }
    }

    /// Diameter ratio of the largest fragment to the parent.
    pub fn size_ratio(&self) -> f64 {
        match self {
            FragmentPattern::TwoSpheres => 0.5f64.cbrt(),
            FragmentPattern::FourSpheres => 0.25f64.cbrt(),
            FragmentPattern::Apollonian => 0.5,
        }
    }

    /// The fragments of a parent of radius `r` (m) whose principal stress directions are
    /// `dirs` (`σ₁`, `σ₂`, `σ₃`: most to least compressive, unit vectors), turned about the
    /// pattern's axis by `angle` (rad).
    pub fn fragments(&self, r: f64, dirs: [DVec3; 3], angle: f64) -> Vec<Fragment> {
        let (major, mid, minor) = (dirs[0], dirs[1], dirs[2]);
        match self {
            FragmentPattern::TwoSpheres => {
                let rf = r * 0.5f64.cbrt();
                let c = r - rf;
                vec![
                    Fragment {
                        offset: minor * c,
                        radius: rf,
                    },
                    Fragment {
                        offset: -minor * c,
                        radius: rf,
                    },
                ]
            }
            FragmentPattern::FourSpheres => {
                let rf = r * 0.25f64.cbrt();
                let c = r - rf;
                // Polar angle of the other three vertices of a regular tetrahedron: cos θ = −1/3.
                let (st, ct) = ((8.0f64 / 9.0).sqrt(), -1.0 / 3.0);
                let mut out = vec![Fragment {
                    offset: major * c,
                    radius: rf,
                }];
                for k in 0..3 {
                    let phi = angle + 2.0 * PI * k as f64 / 3.0;
                    let dir = major * ct + (mid * phi.cos() + minor * phi.sin()) * st;
                    out.push(Fragment {
                        offset: dir * c,
                        radius: rf,
                    });
                }
                out
            }
            FragmentPattern::Apollonian => {
                // Two halves touching at the centre; six spheres tangent to both and to the parent
                // (radius r/3 at 2r/3 from the centre), which also touch their ring neighbours.
                let mut out = vec![
                    Fragment {
                        offset: minor * (0.5 * r),
                        radius: 0.5 * r,
                    },
                    Fragment {
                        offset: -minor * (0.5 * r),
                        radius: 0.5 * r,
                    },
                ];
                for k in 0..6 {
                    let phi = angle + PI * k as f64 / 3.0;
                    out.push(Fragment {
                        offset: (major * phi.cos() + mid * phi.sin()) * (2.0 * r / 3.0),
                        radius: r / 3.0,
                    });
                }
                out
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dirs() -> [DVec3; 3] {
        let a = DVec3::new(1.0, 2.0, 0.5).normalize();
        let b = a.cross(DVec3::Z).normalize();
        [a, b, a.cross(b)]
    }

    #[test]
    fn patterns_stay_inside_and_conserve_what_they_claim() {
        let r = 1e-3;
        for p in [
            FragmentPattern::TwoSpheres,
            FragmentPattern::FourSpheres,
            FragmentPattern::Apollonian,
        ] {
            let f = p.fragments(r, dirs(), 0.7);
            for q in &f {
                assert!(
                    q.offset.length() + q.radius <= r * (1.0 + 1e-12),
                    "{p:?} leaves the envelope"
                );
            }
            let vol: f64 = f.iter().map(|q| q.radius.powi(3)).sum::<f64>() / r.powi(3);
            assert!(
                (vol - p.placed_volume_fraction()).abs() < 1e-12,
                "{p:?}: {vol}"
            );
            // Centre of mass at the parent's centre: linear momentum and position preserved.
            let com: DVec3 = f.iter().map(|q| q.offset * q.radius.powi(3)).sum();
            assert!(com.length() < 1e-18, "{p:?}: {com:?}");
            assert!(
                (f.iter().map(|q| q.radius).fold(0.0, f64::max) / r - p.size_ratio()).abs() < 1e-12
            );
        }
    }

    /// The least clearance of `frags` (about `x`) from the obstacles, beyond what each may keep.
    fn clearance_of(frags: &[Fragment], x: DVec3, obstacles: &[Obstacle]) -> f64 {
        frags
            .iter()
            .flat_map(|f| {
                obstacles.iter().map(move |o| {
                    let c = x + f.offset;
                    let gap = match o.shape {
                        ObstacleShape::Sphere(q, r) => (c - q).length() - f.radius - r,
                        ObstacleShape::Wall(WallShape::Plane { point, normal }) => {
                            (c - point).dot(normal) - f.radius
                        }
                        ObstacleShape::Wall(WallShape::CylinderInside { radius, .. }) => {
                            radius - (c.x * c.x + c.y * c.y).sqrt() - f.radius
                        }
                    };
                    gap + o.allowed_overlap
                })
            })
            .fold(f64::INFINITY, f64::min)
    }

    #[test]
    fn fragments_spread_into_the_room_around_the_parent() {
        let r = 1.0;
        let x = DVec3::new(0.0, 0.0, 3.0);
        let halves = FragmentPattern::TwoSpheres.fragments(r, [DVec3::Z, DVec3::Y, DVec3::X], 0.0);
        // Nothing around: spread until the halves just touch, along their own axis.
        let free = spread_into_voids(&halves, x, &[]);
        let gap = (free[0].offset - free[1].offset).length();
        assert!((gap - 2.0 * free[0].radius).abs() < 1e-12);
        assert!(free[0].offset.normalize().dot(DVec3::X).abs() > 1.0 - 1e-12);
        // Neighbours touching the parent along ±x (its own axis), the bottom platen below,
        // the ring around, room only in y: the halves turn towards y, touch nothing more than
        // the parent did, and the centre of mass stays.
        let mut obstacles = vec![
            Obstacle {
                shape: ObstacleShape::Sphere(x + DVec3::new(1.95, 0.0, 0.0), 1.0),
                allowed_overlap: 0.05,
            },
            Obstacle {
                shape: ObstacleShape::Sphere(x - DVec3::new(2.0, 0.0, 0.0), 1.0),
                allowed_overlap: 0.0,
            },
            Obstacle {
                shape: ObstacleShape::Wall(WallShape::Plane {
                    point: DVec3::new(0.0, 0.0, 2.0),
                    normal: DVec3::Z,
                }),
                allowed_overlap: 0.0,
            },
        ];
        for z in [-1.0, 1.0] {
            obstacles.push(Obstacle {
                shape: ObstacleShape::Sphere(x + DVec3::new(0.0, 0.0, 2.0 * z), 1.0),
                allowed_overlap: 0.0,
            });
        }
        obstacles.push(Obstacle {
            shape: ObstacleShape::Wall(WallShape::CylinderInside {
                center_x: 0.0,
                center_y: 0.0,
                radius: 10.0,
            }),
            allowed_overlap: 0.0,
        });
        let spread = spread_into_voids(&halves, x, &obstacles);
        assert!(clearance_of(&spread, x, &obstacles) >= -1e-12);
        assert!(clearance_of(&halves, x, &obstacles) >= -1e-12);
        let com: DVec3 = spread.iter().map(|f| f.offset).sum();
        assert!(com.length() < 1e-12);
        let gap = (spread[0].offset - spread[1].offset).length();
        assert!(
            gap > (halves[0].offset - halves[1].offset).length() * 2.0,
            "{gap}"
        );
        assert!(spread[0].offset.normalize().dot(DVec3::Y).abs() > 0.9);
        // Boxed in on every side: they stay in the envelope.
        let boxed: Vec<Obstacle> = [DVec3::X, DVec3::Y, DVec3::Z]
            .iter()
            .flat_map(|&d| [d, -d])
            .map(|d| Obstacle {
                shape: ObstacleShape::Sphere(x + d * 1.5, 0.5),
                allowed_overlap: 0.0,
            })
            .chain((0..40).map(|k| {
                let t = k as f64 * 0.7;
                let d = DVec3::new(
                    t.cos() * (1.3 * t).sin(),
                    t.sin() * (1.3 * t).sin(),
                    (1.3 * t).cos(),
                );
                Obstacle {
                    shape: ObstacleShape::Sphere(x + d * 1.5, 0.5),
                    allowed_overlap: 0.0,
                }
            }))
            .collect();
        let kept = spread_into_voids(&halves, x, &boxed);
        assert!(clearance_of(&kept, x, &boxed) >= -1e-12);
        // Touching patterns are left alone.
        let apo = FragmentPattern::Apollonian.fragments(r, dirs(), 0.3);
        assert_eq!(spread_into_voids(&apo, x, &[]), apo);
    }

    #[test]
    fn reinserted_fragments_keep_the_volume_and_overlap_nothing_where_there_is_room() {
        let r = 1.0;
        let x = DVec3::new(0.0, 0.0, 3.0);
        let cube = |f: &[Fragment]| f.iter().map(|q| q.radius.powi(3)).sum::<f64>();
        for pattern in [FragmentPattern::TwoSpheres, FragmentPattern::FourSpheres] {
            let frags = pattern.fragments(r, dirs(), 0.3);
            // A neighbour pressed into the parent by 0.3 r, a platen below it, the ring far.
            let obstacles = [
                Obstacle {
                    shape: ObstacleShape::Sphere(x + DVec3::new(1.7, 0.0, 0.0), 1.0),
                    allowed_overlap: 0.3,
                },
                Obstacle {
                    shape: ObstacleShape::Wall(WallShape::Plane {
                        point: DVec3::new(0.0, 0.0, 1.8),
                        normal: DVec3::Z,
                    }),
                    allowed_overlap: 0.0,
                },
            ];
            let placed = reinsert(&frags, x, r, &obstacles, 0.05);
            assert!(
                (cube(&placed) - cube(&frags)).abs() < 1e-12,
                "{pattern:?}: volume"
            );
            // Nothing overlaps: the obstacles (strictly) or each other.
            let strict: Vec<Obstacle> = obstacles
                .iter()
                .map(|o| Obstacle {
                    allowed_overlap: 0.0,
                    ..*o
                })
                .collect();
            assert!(clearance_of(&placed, x, &strict) >= -1e-12, "{pattern:?}");
            for (a, fa) in placed.iter().enumerate() {
                for fb in &placed[a + 1..] {
                    let gap = (fa.offset - fb.offset).length() - fa.radius - fb.radius;
                    assert!(gap >= -1e-12, "{pattern:?}: fragments overlap by {gap}");
                }
            }
            // The centre one is shrunk to the room left by the neighbour's 0.3 r overlap.
            assert!((placed[0].radius - 0.7f64.min(frags[0].radius)).abs() < 1e-12);
            assert_eq!(placed[0].offset, DVec3::ZERO);
        }
        // Boxed in: what finds no room stays inside the envelope.
        let boxed: Vec<Obstacle> = fibonacci_sphere(200)
            .into_iter()
            .map(|d| Obstacle {
                shape: ObstacleShape::Sphere(x + d * 1.3, 0.31),
                allowed_overlap: 0.0,
            })
            .collect();
        let halves = FragmentPattern::TwoSpheres.fragments(r, dirs(), 0.0);
        let kept = reinsert(&halves, x, r, &boxed, 0.5);
        assert!((cube(&kept) - cube(&halves)).abs() < 1e-12);
        assert!(
            kept.iter()
                .all(|f| f.offset.length() + f.radius <= r + 1e-12)
        );
    }

    #[test]
    fn apollonian_fragments_do_not_overlap() {
        let r = 1.0;
        let f = FragmentPattern::Apollonian.fragments(r, dirs(), 0.3);
        assert_eq!(f.len(), 8);
        for a in 0..f.len() {
            for b in a + 1..f.len() {
                let gap = (f[a].offset - f[b].offset).length() - f[a].radius - f[b].radius;
                assert!(gap > -1e-12, "fragments {a} and {b} overlap by {}", -gap);
            }
        }
    }

    #[test]
    fn two_spheres_lie_along_the_minor_direction() {
        let d = dirs();
        let f = FragmentPattern::TwoSpheres.fragments(1.0, d, 0.0);
        assert!((f[0].offset.normalize().dot(d[2]) - 1.0).abs() < 1e-12);
        // Birth overlap of the two halves: about 0.59 d (SCIENCE.md §5).
        let overlap = 2.0 * f[0].radius - (f[0].offset - f[1].offset).length();
        assert!((overlap / 2.0 - 0.5874).abs() < 1e-3, "{}", overlap / 2.0);
    }
}
