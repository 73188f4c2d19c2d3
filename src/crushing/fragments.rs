//! Fragment patterns (SCIENCE.md §5): where the fragments of a crushed sphere go and how big
//! they are, as pure geometry relative to the parent's centre. All patterns lie inside the
//! parent's envelope.

use crate::math::DVec3;
use std::f64::consts::PI;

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
