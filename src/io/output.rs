//! The run folder: the tables, VTK series, packings, plots and summary a run writes.
//! Tables are rewritten whole (atomically) at every record, so a stopped run leaves complete
//! files up to its last recorded state.

use super::atomic::{write_atomic, write_bytes_atomic};
use super::run_folder::breakage_settings;
use super::vtk;
use crate::analysis::breakage::{crushed_fraction, percent_passing};
use crate::analysis::results::{GradingState, derive_compression_columns};
use crate::analysis::stress::particle_stresses;
use crate::analysis::tables::{CompressionRow, HistogramRow, StatsRow};
use crate::protocol::oedometer::StageProgress;
use crate::protocol::{Observer, OedometerTest, Record};
use anyhow::Context;
use std::path::{Path, PathBuf};

/// Columns of `energy.csv`.
pub const ENERGY_COLUMNS: &str = "stage,step,boundary_work_j,gravity_work_j,elastic_j,kinetic_j,friction_j,viscous_j,local_damping_j,replacement_j,release_j,stiffening_j,residual_j";

/// Columns of `crush_events.csv`.
pub const EVENT_COLUMNS: &str = "stage,step,sigma_v_pa,parent_id,generation,x_m,y_m,z_m,diameter_m,tensile_stress_pa,strength_pa,hazard,f,i_d,n_fragments,fragment_ids,pattern,parent_elastic_j,kinetic_change_j,mass_lost_kg,release_volume_m3,near_release";
/// Columns of `particle_stats.csv` (the fields of [`StatsRow`]).
pub const STATS_COLUMNS: &str = "stage,step,sigma_v_pa,i_d_low,i_d_high,count,n_rattlers,coordination_mean,contact_force_mean_n,f_mean,f_p10,f_p50,f_p90,fit,fit_param1,fit_param2,hazard_sum,weight_sum,carried,p_crush";
/// Columns of `f_histograms.csv` (the fields of [`HistogramRow`]).
pub const HISTOGRAM_COLUMNS: &str = "stage,step,sigma_v_pa,i_d_low,i_d_high,f_low,f_high,count";

/// What the writer of a run folder has accumulated (part of the checkpoint).
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct OutputState {
    records: Vec<Record>,
    rows: Vec<CompressionRow>,
    gradings: Vec<GradingState>,
    sieves: Vec<f64>,
    stats_rows: Vec<StatsRow>,
    histogram_rows: Vec<HistogramRow>,
    vtk_entries: Vec<(f64, String)>,
    contact_entries: Vec<(f64, String)>,
    /// Wall time of the earlier sessions of a resumed run, s: at a checkpoint, the run's wall
    /// time so far.
    pub wall_seconds_before: f64,
}

/// Writes a run folder as the test records its states, and its checkpoints.
pub struct RunOutput {
    /// The folder.
    pub dir: PathBuf,
    /// Write VTK files.
    pub vtk: bool,
    state: OutputState,
    /// Progress callback (progress bar).
    pub on_progress: Box<dyn FnMut(&StageProgress) + Send>,
    /// Set (by a signal handler) to stop the run at the next equilibrium check.
    pub stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    /// Wall time between checkpoints inside a stage (`None`: only at recorded states).
    pub checkpoint_every: Option<std::time::Duration>,
    last_checkpoint: std::time::Instant,
    /// Wall time of the sessions before this one (from the checkpoint it continues), s.
    wall_before_session: f64,
    /// When this session started, for the wall time a checkpoint carries over.
    session_started: std::time::Instant,
    /// Stop (as a signal would) at the first equilibrium check at or after this step.
    pub stop_at_step: Option<u64>,
    stop_hit: bool,
}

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
        Ok(Self::with_state(dir, vtk, OutputState::default()))
    }

    /// The writer of an existing run folder, continuing from a checkpoint's state.
    pub fn with_state(dir: &Path, vtk: bool, state: OutputState) -> Self {
        let wall_before_session = state.wall_seconds_before;
        RunOutput {
            dir: dir.into(),
            vtk,
            state,
            on_progress: Box::new(|_| {}),
            stop: Default::default(),
            checkpoint_every: None,
            last_checkpoint: std::time::Instant::now(),
            wall_before_session,
            session_started: std::time::Instant::now(),
            stop_at_step: None,
            stop_hit: false,
        }
    }

    /// Writes the state of `w` into `fault/` (particles and force chains for ParaView), for a
    /// run stopped by a numerical fault.
    pub fn write_fault_snapshot(&self, w: &crate::dem::World) -> std::io::Result<()> {
        let dir = self.dir.join("fault");
        std::fs::create_dir_all(&dir)?;
        Self::write_frame(w, &dir, "particles.vtu", "contacts.vtu")
    }

    /// What it holds (for a checkpoint).
    pub fn state(&self) -> &OutputState {
        &self.state
    }

    /// Starts this session's clock (the time its checkpoints carry over to a resumed run).
    pub fn start_session(&mut self, started: std::time::Instant) {
        self.session_started = started;
    }

    /// Wall time of the whole run so far, s: the earlier sessions' and this one's.
    pub fn wall_seconds(&self) -> f64 {
        self.wall_before_session + self.session_started.elapsed().as_secs_f64()
    }

    fn stopping(&self) -> bool {
        self.stop_hit || self.stop.load(std::sync::atomic::Ordering::SeqCst)
    }

    fn write_crushing_tables(&mut self, t: &OedometerTest, rec: &Record) -> std::io::Result<()> {
        let (stage, step, sigma_v_pa) = (rec.stage, rec.step, rec.state.sigma_v_pa);
        let edges = crate::crushing::f_histogram_edges();
        for b in &t.last_statistics {
            let fit = b.fit.map(|f| f.columns());
            self.state.stats_rows.push(StatsRow {
                stage,
                step,
                sigma_v_pa,
                i_d_low: b.i_d_low,
                i_d_high: b.i_d_high,
                count: b.count,
                n_rattlers: b.n_rattlers,
                coordination_mean: b.coordination_mean,
                contact_force_mean_n: b.contact_force_mean_n,
                f_mean: b.f_mean,
                f_p10: b.f_p10,
                f_p50: b.f_p50,
                f_p90: b.f_p90,
                fit: fit.map_or(String::new(), |f| f.0.to_string()),
                fit_param1: fit.map(|f| f.1),
                fit_param2: fit.map(|f| f.2),
                hazard_sum: b.hazard_sum,
                weight_sum: b.weight_sum,
                carried: b.carried,
                p_crush: b.p_crush,
            });
            for (k, &count) in b.f_histogram.iter().enumerate() {
                if count > 0 {
                    self.state.histogram_rows.push(HistogramRow {
                        stage,
                        step,
                        sigma_v_pa,
                        i_d_low: b.i_d_low,
                        i_d_high: b.i_d_high,
                        f_low: if k == 0 { 0.0 } else { edges[k - 1] },
                        f_high: edges[k],
                        count,
                    });
                }
            }
        }
        super::tables::write_rows(&self.dir.join("particle_stats.csv"), &self.state.stats_rows)?;
        super::tables::write_rows(
            &self.dir.join("f_histograms.csv"),
            &self.state.histogram_rows,
        )?;
        write_atomic(&self.dir.join("crush_events.csv"), |w| {
            writeln!(w, "{EVENT_COLUMNS}")?;
            for e in &t.crusher.events {
                let ids: Vec<String> = e.fragment_ids.iter().map(|i| i.to_string()).collect();
                writeln!(
                    w,
                    "{},{},{:e},{},{},{:e},{:e},{:e},{:e},{:e},{:e},{},{:.6},{:.6},{},{},{},{:e},{:e},{:e},{:e},{}",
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
                    e.pattern.name(),
                    e.parent_elastic_j,
                    e.kinetic_change_j,
                    e.mass_lost_kg,
                    e.release_volume_m3,
                    e.near_release as u8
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
        if self.state.sieves.is_empty() {
            // Fixed for the run, so every state shares the sieves: from below the finest
            // fragment the comminution limit allows (apollonian's d/3) to above the largest grain.
            let (lo, hi) = d
                .iter()
                .fold((f64::INFINITY, 0.0f64), |(a, b), &x| (a.min(x), b.max(x)));
            self.state.sieves = c.analysis.sieves(lo, hi, c.crushing.d_min_m);
        }
        let lost_kg = t.crusher.mass_lost_kg;
        let lost_volume = lost_kg / c.material.density_kg_m3;
        self.state.gradings.push(GradingState {
            stage: rec.stage,
            step: rec.step,
            sigma_v_pa: rec.state.sigma_v_pa,
            percent_passing: percent_passing(&d, lost_volume, &self.state.sieves),
            sieve_m: self.state.sieves.clone(),
        });
        let s = &rec.state;
        let v = &rec.volume;
        // The record itself is the last one already.
        let previous_release_j =
            (self.state.records.iter().rev().nth(1)).map_or(0.0, |r| r.energy.release_j);
        self.state.rows.push(CompressionRow {
            stage: rec.stage,
            step: rec.step,
            target_pa: rec.target_pa,
            sigma_v_pa: s.sigma_v_pa,
            sigma_top_pa: s.sigma_top_pa,
            sigma_bottom_pa: s.sigma_bottom_pa,
            sigma_h_pa: s.sigma_h_pa,
            void_ratio: rec.void_ratio(),
            void_ratio_nominal: v.void_ratio_nominal(),
            void_ratio_spheres: v.void_ratio_spheres(),
            hidden_volume_fraction: v.hidden_fraction(),
            lens_sibling_fraction: v.union.lens_sibling_m3 / v.solid_m3(),
            lens_ordinary_fraction: v.union.lens_ordinary_m3 / v.solid_m3(),
            wall_cap_fraction: v.union.outside_m3 / v.solid_m3(),
            lost_volume_m3: v.lost_m3,
            axial_strain: rec.axial_strain,
            k0: s.k0,
            coordination_number: s.coordination_number,
            n_particles: rec.n_particles,
            n_crushed: rec.n_crushed,
            unbalanced_force_ratio: s.unbalanced_force_ratio,
            inertial_number: rec.inertial_number,
            height_m: s.height_m,
            crushed_fraction: crushed_fraction(&p.mass, &p.generation, lost_kg),
            release_volume_m3: rec.release.volume_m3,
            release_sigma_dv_j: rec.release.sigma_dv_j,
            release_work_j: rec.energy.release_j - previous_release_j,
            release_peak_speed_m_s: rec.release.peak_speed_m_s,
            release_inertial_number: rec.release.max_inertial_number,
            release_inertial_number_p50: rec.release.inertial_number_quantile(0.5),
            release_inertial_number_p99: rec.release.inertial_number_quantile(0.99),
            release_steps_p50: rec.release.duration_quantile(0.5),
            release_steps_max: rec.release.longest_steps,
            crushes_near_release: rec.release.events_near_release,
            void_ratio_at_target: rec.void_ratio_at_target,
            ..Default::default()
        });
        derive_compression_columns(
            &mut self.state.rows,
            &self.state.gradings,
            &breakage_settings(c),
        );
    }

    fn write_tables(&self) -> std::io::Result<()> {
        super::tables::write_rows(&self.dir.join("compression.csv"), &self.state.rows)?;
        let grading: Vec<_> = self.state.gradings.iter().flat_map(|g| g.rows()).collect();
        super::tables::write_rows(&self.dir.join("grading.csv"), &grading)?;
        write_atomic(&self.dir.join("energy.csv"), |w| {
            writeln!(w, "{ENERGY_COLUMNS}")?;
            for r in &self.state.records {
                let e = &r.energy;
                writeln!(
                    w,
                    "{},{},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e}",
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
                    e.release_j,
                    e.stiffening_j,
                    e.residual_j
                )?;
            }
            Ok(())
        })
    }

    /// Writes the particles and the force chains of `w` as `dir/particles_name` and
    /// `dir/contacts_name`.
    fn write_frame(
        w: &crate::dem::World,
        dir: &Path,
        pname: &str,
        cname: &str,
    ) -> std::io::Result<()> {
        let p = &w.particles;
        let (stress, count) = particle_stresses(w);
        let pos: Vec<[f64; 3]> = p.pos.iter().map(|x| x.to_array()).collect();
        let vel: Vec<[f64; 3]> = p.vel.iter().map(|x| x.to_array()).collect();
        let st: Vec<[f64; 6]> = stress.iter().map(|s| s.0).collect();
        vtk::write_particles_vtu(
            &dir.join(pname),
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
        debug_assert!(
            !c.results_stale(),
            "per-pair results read after a sums-only stage"
        );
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
        for c in w.wall_contacts.iter() {
            let (k, f) = (c.particle as usize, c.force);
            if f != crate::math::DVec3::ZERO {
                let (n, d) = w.walls[c.wall as usize].normal_and_distance(p.pos[k]);
                ends.push((p.pos[k].to_array(), (p.pos[k] - n * d).to_array()));
                fnorm.push(f.dot(n).max(0.0));
                ftan.push((f - n * f.dot(n)).length());
                force.push(f.to_array());
                wall.push(true);
            }
        }
        vtk::write_contacts_vtu(
            &dir.join(cname),
            &vtk::ContactFrame {
                endpoints: &ends,
                normal_force: &fnorm,
                tangential_force: &ftan,
                force: &force,
                is_wall: &wall,
            },
        )
    }

    fn write_vtk(&mut self, t: &OedometerTest) -> std::io::Result<()> {
        let name = format!("particles_{:04}.vtu", self.state.records.len() - 1);
        let cname = format!("contacts_{:04}.vtu", self.state.records.len() - 1);
        Self::write_frame(&t.world, &self.dir.join("vtk"), &name, &cname)?;
        // ParaView's time axis is the record number; the stress is in compression.csv.
        let idx = self.state.records.len() as f64 - 1.0;
        self.state.vtk_entries.push((idx, format!("vtk/{name}")));
        self.state
            .contact_entries
            .push((idx, format!("vtk/{cname}")));
        vtk::write_pvd(&self.dir.join("particles.pvd"), &self.state.vtk_entries)?;
        vtk::write_pvd(&self.dir.join("contacts.pvd"), &self.state.contact_entries)
    }

    /// The records written so far.
    pub fn records(&self) -> &[Record] {
        &self.state.records
    }
}

impl Observer for RunOutput {
    fn progress(&mut self, p: &StageProgress) -> Result<(), String> {
        (self.on_progress)(p);
        Ok(())
    }

    fn pause(&mut self, w: &crate::dem::World) -> bool {
        if self.stop_at_step.is_some_and(|s| w.step >= s) {
            self.stop_at_step = None;
            self.stop_hit = true;
        }
        self.stopping()
            || self
                .checkpoint_every
                .is_some_and(|d| self.last_checkpoint.elapsed() >= d)
    }

    fn checkpoint(
        &mut self,
        test: &OedometerTest,
        cursor: &crate::protocol::Cursor,
    ) -> anyhow::Result<()> {
        self.state.wall_seconds_before = self.wall_seconds();
        super::checkpoint::write(&self.dir, cursor, test, &self.state)?;
        self.last_checkpoint = std::time::Instant::now();
        Ok(())
    }

    fn stop_requested(&mut self) -> bool {
        self.stopping()
    }

    fn record(&mut self, t: &OedometerTest, rec: &Record) -> anyhow::Result<()> {
        self.state.records.push(*rec);
        self.measure_state(t, rec);
        self.write_tables()?;
        self.write_crushing_tables(t, rec)?;
        if self.vtk {
            self.write_vtk(t)?;
        }
        Ok(())
    }
}
