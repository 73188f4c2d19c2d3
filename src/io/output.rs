//! The run folder: the tables, VTK series, packings, plots and summary a run writes.
//! Tables are rewritten whole (atomically) at every record, so a stopped run leaves complete
//! files up to its last recorded state.

use super::atomic::{write_atomic, write_bytes_atomic};
use super::run_folder::breakage_settings;
use super::vtk;
use crate::analysis::breakage::{crushed_fraction, percent_passing, sieve_series};
use crate::analysis::results::{GradingState, derive_compression_columns};
use crate::analysis::stress::particle_stresses;
use crate::analysis::tables::CompressionRow;
use crate::protocol::oedometer::StageProgress;
use crate::protocol::{Observer, OedometerTest, Record};
use anyhow::Context;
use std::path::{Path, PathBuf};

/// Columns of `energy.csv`.
pub const ENERGY_COLUMNS: &str = "stage,step,boundary_work_j,gravity_work_j,elastic_j,kinetic_j,friction_j,viscous_j,local_damping_j,replacement_j,stiffening_j,residual_j";

/// Columns of `crush_events.csv`.
pub const EVENT_COLUMNS: &str = "stage,step,sigma_v_pa,parent_id,generation,x_m,y_m,z_m,diameter_m,tensile_stress_pa,strength_pa,hazard,f,i_d,n_fragments,fragment_ids,pattern,parent_elastic_j,kinetic_change_j,mass_lost_kg";
/// Columns of `particle_stats.csv`.
pub const STATS_COLUMNS: &str = "stage,step,sigma_v_pa,i_d_low,i_d_high,count,n_rattlers,coordination_mean,contact_force_mean_n,f_mean,f_p10,f_p50,f_p90,fit,fit_param1,fit_param2,hazard_sum,weight_sum,carried,p_crush";
/// Columns of `f_histograms.csv`.
pub const HISTOGRAM_COLUMNS: &str = "stage,step,sigma_v_pa,i_d_low,i_d_high,f_low,f_high,count";

/// Writes a CSV of pre-formatted rows atomically.
fn write_rows(path: &Path, header: &str, rows: &[String]) -> std::io::Result<()> {
    write_atomic(path, |w| {
        writeln!(w, "{header}")?;
        for r in rows {
            writeln!(w, "{r}")?;
        }
        Ok(())
    })
}

/// Writes a run folder as the test records its states.
pub struct RunOutput {
    /// The folder.
    pub dir: PathBuf,
    /// Write VTK files.
    pub vtk: bool,
    records: Vec<Record>,
    rows: Vec<CompressionRow>,
    gradings: Vec<GradingState>,
    sieves: Vec<f64>,
    stats_rows: Vec<String>,
    histogram_rows: Vec<String>,
    vtk_entries: Vec<(f64, String)>,
    contact_entries: Vec<(f64, String)>,
    /// Progress callback (progress bar).
    pub on_progress: Box<dyn FnMut(&StageProgress)>,
    /// Set (by a signal handler) to stop the run at the next equilibrium check.
    pub stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

/// The message a run stopped by [`RunOutput::stop`] ends with.
pub const INTERRUPTED: &str = "interrupted by a signal";

impl RunOutput {
    /// Creates the folder (and `vtk/`, `plots/`).
    pub fn create(dir: &Path, vtk: bool) -> anyhow::Result<Self> {
        std::fs::create_dir_all(dir.join("plots"))
            .with_context(|| format!("cannot create {}", dir.display()))?;
        if vtk {
            std::fs::create_dir_all(dir.join("vtk"))
                .with_context(|| format!("cannot create {}/vtk", dir.display()))?;
        }
        // Fail early on an unwritable folder, before any simulation time is spent.
        write_bytes_atomic(&dir.join(".write_test"), b"ok")
            .with_context(|| format!("{} is not writable", dir.display()))?;
        let _ = std::fs::remove_file(dir.join(".write_test"));
        Ok(RunOutput {
            dir: dir.into(),
            vtk,
            records: Vec::new(),
            rows: Vec::new(),
            gradings: Vec::new(),
            sieves: Vec::new(),
            stats_rows: Vec::new(),
            histogram_rows: Vec::new(),
            vtk_entries: Vec::new(),
            contact_entries: Vec::new(),
            on_progress: Box::new(|_| {}),
            stop: Default::default(),
        })
    }

    fn write_crushing_tables(&mut self, t: &OedometerTest, rec: &Record) -> std::io::Result<()> {
        let head = format!("{},{},{:e}", rec.stage, rec.step, rec.state.sigma_v_pa);
        for b in &t.last_statistics {
            let (name, p1, p2) = b
                .fit
                .map(|f| f.columns())
                .unwrap_or(("", f64::NAN, f64::NAN));
            self.stats_rows.push(format!(
                "{head},{:.6e},{:.6e},{},{},{:.4},{:.6e},{:.6},{:.6},{:.6},{:.6},{},{:.6},{:.6},{:.6e},{:.6e},{:.6e},{:.6}",
                b.i_d_low, b.i_d_high, b.count, b.n_rattlers, b.coordination_mean, b.contact_force_mean_n, b.f_mean, b.f_p10, b.f_p50, b.f_p90, name, p1, p2, b.hazard_sum, b.weight_sum, b.carried, b.p_crush
            ));
            let edges = crate::crushing::f_histogram_edges();
            for (k, &c) in b.f_histogram.iter().enumerate() {
                if c > 0 {
                    let lo = if k == 0 { 0.0 } else { edges[k - 1] };
                    self.histogram_rows.push(format!(
                        "{head},{:.6e},{:.6e},{lo:.4},{:.4},{c}",
                        b.i_d_low, b.i_d_high, edges[k]
                    ));
                }
            }
        }
        write_rows(
            &self.dir.join("particle_stats.csv"),
            STATS_COLUMNS,
            &self.stats_rows,
        )?;
        write_rows(
            &self.dir.join("f_histograms.csv"),
            HISTOGRAM_COLUMNS,
            &self.histogram_rows,
        )?;
        write_atomic(&self.dir.join("crush_events.csv"), |w| {
            writeln!(w, "{EVENT_COLUMNS}")?;
            for e in &t.crusher.events {
                let ids: Vec<String> = e.fragment_ids.iter().map(|i| i.to_string()).collect();
                writeln!(
                    w,
                    "{},{},{:e},{},{},{:e},{:e},{:e},{:e},{:e},{:e},{},{:.6},{:.6},{},{},{},{:e},{:e},{:e}",
                    e.stage,
                    e.step,
                    e.sigma_v_pa,
                    e.parent_id,
                    e.generation,
                    e.position[0],
                    e.position[1],
                    e.position[2],
                    e.diameter_m,
                    e.tensile_stress_pa,
                    e.strength_pa,
                    e.hazard.map(|h| format!("{h:.6e}")).unwrap_or_default(),
                    e.f,
                    e.i_d,
                    e.fragment_ids.len(),
                    ids.join(";"),
                    e.pattern,
                    e.parent_elastic_j,
                    e.kinetic_change_j,
                    e.mass_lost_kg
                )?;
            }
            Ok(())
        })
    }

    /// The grading and the measured row of `compression.csv` of the state just recorded.
    fn measure_state(&mut self, t: &OedometerTest, rec: &Record) {
        let p = &t.world.particles;
        let c = &t.config;
        let d: Vec<f64> = p.radius.iter().map(|r| 2.0 * r).collect();
        if self.sieves.is_empty() {
            // Fixed for the run, so every state shares the sieves: from below the finest
            // fragment the comminution limit allows (apollonian's d/3) to above the largest grain.
            let (lo, hi) = d
                .iter()
                .fold((f64::INFINITY, 0.0f64), |(a, b), &x| (a.min(x), b.max(x)));
            let lower = c.analysis.lower_size_m(c.crushing.d_min_m);
            self.sieves = sieve_series(lo.min(lower).min(c.crushing.d_min_m / 3.0), hi);
        }
        let lost_kg = t.crusher.mass_lost_kg;
        let lost_volume = lost_kg / c.material.density_kg_m3;
        self.gradings.push(GradingState {
            stage: rec.stage,
            step: rec.step,
            sigma_v_pa: rec.state.sigma_v_pa,
            percent_passing: percent_passing(&d, lost_volume, &self.sieves),
            sieve_m: self.sieves.clone(),
        });
        let s = &rec.state;
        self.rows.push(CompressionRow {
            stage: rec.stage,
            step: rec.step,
            target_pa: rec.target_pa,
            sigma_v_pa: s.sigma_v_pa,
            sigma_top_pa: s.sigma_top_pa,
            sigma_bottom_pa: s.sigma_bottom_pa,
            sigma_h_pa: s.sigma_h_pa,
            void_ratio: s.void_ratio,
            axial_strain: rec.axial_strain,
            k0: s.k0,
            coordination_number: s.coordination_number,
            n_particles: rec.n_particles,
            n_crushed: rec.n_crushed,
            unbalanced_force_ratio: s.unbalanced_force_ratio,
            inertial_number: rec.inertial_number,
            height_m: s.height_m,
            crushed_fraction: crushed_fraction(&p.mass, &p.generation, lost_kg),
            ..Default::default()
        });
        derive_compression_columns(&mut self.rows, &self.gradings, &breakage_settings(c));
    }

    fn write_tables(&self) -> std::io::Result<()> {
        super::tables::write_rows(&self.dir.join("compression.csv"), &self.rows)?;
        let grading: Vec<_> = self.gradings.iter().flat_map(|g| g.rows()).collect();
        super::tables::write_rows(&self.dir.join("grading.csv"), &grading)?;
        write_atomic(&self.dir.join("energy.csv"), |w| {
            writeln!(w, "{ENERGY_COLUMNS}")?;
            for r in &self.records {
                let e = &r.energy;
                writeln!(
                    w,
                    "{},{},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e}",
                    r.stage,
                    r.step,
                    e.boundary_work_j,
                    e.gravity_work_j,
                    e.elastic_j,
                    e.kinetic_j,
                    e.friction_j,
                    e.viscous_j,
                    e.local_damping_j,
                    e.replacement_j,
                    e.stiffening_j,
                    e.residual_j
                )?;
            }
            Ok(())
        })
    }

    fn write_vtk(&mut self, t: &OedometerTest, rec: &Record) -> std::io::Result<()> {
        let w = &t.world;
        let p = &w.particles;
        let (stress, count) = particle_stresses(w);
        let name = format!("particles_{:04}.vtu", self.records.len() - 1);
        let pos: Vec<[f64; 3]> = p.pos.iter().map(|x| x.to_array()).collect();
        let vel: Vec<[f64; 3]> = p.vel.iter().map(|x| x.to_array()).collect();
        let st: Vec<[f64; 6]> = stress.iter().map(|s| s.0).collect();
        vtk::write_particles_vtu(
            &self.dir.join("vtk").join(&name),
            &vtk::ParticleFrame {
                ids: &p.id,
                positions: &pos,
                radii: &p.radius,
                velocities: &vel,
                stress: &st,
                contact_count: &count,
            },
        )?;
        // Force chains: touching pairs and wall contacts.
        let c = &w.contacts;
        let (mut ends, mut fnorm, mut ftan, mut force, mut wall) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for k in 0..c.len() {
            if c.normal_force[k] > 0.0 {
                let (a, b) = (c.i[k] as usize, c.j[k] as usize);
                let n = (p.pos[a] - p.pos[b]).normalize_or_zero();
                let f = c.force[k];
                ends.push((p.pos[a].to_array(), p.pos[b].to_array()));
                fnorm.push(c.normal_force[k]);
                ftan.push((f - n * f.dot(n)).length());
                force.push(f.to_array());
                wall.push(false);
            }
        }
        let nw = w.walls.len();
        for k in 0..p.len() {
            for (wi, wl) in w.walls.iter().enumerate() {
                let f = w.wall_force[k * nw + wi];
                if f != crate::math::DVec3::ZERO {
                    let (n, d) = wl.normal_and_distance(p.pos[k]);
                    ends.push((p.pos[k].to_array(), (p.pos[k] - n * d).to_array()));
                    fnorm.push(f.dot(n).max(0.0));
                    ftan.push((f - n * f.dot(n)).length());
                    force.push(f.to_array());
                    wall.push(true);
                }
            }
        }
        let cname = format!("contacts_{:04}.vtu", self.records.len() - 1);
        vtk::write_contacts_vtu(
            &self.dir.join("vtk").join(&cname),
            &vtk::ContactFrame {
                endpoints: &ends,
                normal_force: &fnorm,
                tangential_force: &ftan,
                force: &force,
                is_wall: &wall,
            },
        )?;
        // ParaView's time axis is the record number; the stress is in compression.csv.
        let idx = self.records.len() as f64 - 1.0;
        let _ = rec;
        self.vtk_entries.push((idx, format!("vtk/{name}")));
        self.contact_entries.push((idx, format!("vtk/{cname}")));
        vtk::write_pvd(&self.dir.join("particles.pvd"), &self.vtk_entries)?;
        vtk::write_pvd(&self.dir.join("contacts.pvd"), &self.contact_entries)
    }

    /// The records written so far.
    pub fn records(&self) -> &[Record] {
        &self.records
    }
}

impl Observer for RunOutput {
    fn progress(&mut self, p: &StageProgress) -> Result<(), String> {
        (self.on_progress)(p);
        if self.stop.load(std::sync::atomic::Ordering::SeqCst) {
            return Err(INTERRUPTED.into());
        }
        Ok(())
    }

    fn record(&mut self, t: &OedometerTest, rec: &Record) -> anyhow::Result<()> {
        self.records.push(*rec);
        self.measure_state(t, rec);
        self.write_tables()?;
        self.write_crushing_tables(t, rec)?;
        if self.vtk {
            self.write_vtk(t, rec)?;
        }
        Ok(())
    }
}
