//! `foamdem check` and the top of `foamdem run`: what the run will contain, one writer per
//! stage.

use super::{FluidChoice, Scene};
use std::fmt::Write;

impl Scene {
    /// What the run will contain, for `foamdem check` and the top of `foamdem run`.
    pub fn summary(&self) -> String {
        let mut s = String::new();
        self.write_input(&mut s);
        let _ = writeln!(s, "stages:");
        self.write_dem(&mut s);
        match &self.coupling {
            None => {
                let _ = writeln!(s, "  fluid      none (dry granular scene: no fluid grid, no mapping)");
            }
            Some(_) => self.write_coupled(&mut s),
        }
        self.write_output(&mut s);
        self.write_memory(&mut s);
        for w in &self.warnings {
            let _ = writeln!(s, "warning      {w}");
        }
        s
    }

    /// The scene, domain, particles, gas and its scales, contact and time lines.
    fn write_input(&self, s: &mut String) {
        let n = self.particle_count();
        let l = self.domain.length;
        let d = self.particles.mean_diameter;
        let periodic: Vec<&str> = self.domain.periodic.iter().map(|&p| if p { "periodic" } else { "walls" }).collect();
        let _ = writeln!(s, "scene        {}", self.source.display());
        let _ = writeln!(
            s,
            "domain       {:.4e} x {:.4e} x {:.4e} m ({:.1} x {:.1} x {:.1} d), x {}, y {}, z {}",
            l.x,
            l.y,
            l.z,
            l.x / d,
            l.y / d,
            l.z / d,
            periodic[0],
            periodic[1],
            periodic[2]
        );
        let dmin = self.particles.diameters.iter().cloned().fold(f64::INFINITY, f64::min);
        let dmax = self.particles.diameters.iter().cloned().fold(0.0, f64::max);
        let sizes = if dmin == dmax {
            format!("d = {d:.4e} m")
        } else {
            format!("d = {dmin:.3e}..{dmax:.3e} m (mean {d:.3e})")
        };
        let _ = writeln!(
            s,
            "particles    {n}, {sizes}, rho_p = {} kg/m^3, phi = {:.4}, placement {:?}, velocity {:?}",
            self.particles.density,
            self.volume_fraction(),
            self.particles.placement,
            self.particles.velocity
        );
        if let Some(f) = &self.fluid {
            let _ = writeln!(
                s,
                "gas          rho_f = {:.4} kg/m^3, mu_f = {:.4e} Pa s, rho_p/rho_f = {:.1}{}",
                f.fluid.density,
                f.fluid.viscosity,
                self.particles.density / f.fluid.density,
                if self.dimensionless_input { " (from Re_p, Fr_p, density ratio)" } else { "" }
            );
            if f.terminal_velocity.is_finite() {
                let re = f.fluid.density * d * f.terminal_velocity_wen_yu / f.fluid.viscosity;
                let fr = f.terminal_velocity_wen_yu.powi(2) / (self.gravity.norm() * d);
                let _ = writeln!(
                    s,
                    "scales       u_t = {:.4} m/s ({}), Wen-Yu u_t = {:.4} m/s, Re_p = {re:.4}, Fr_p = {fr:.3}",
                    f.terminal_velocity, f.drag_law, f.terminal_velocity_wen_yu
                );
            } else {
                let _ = writeln!(s, "scales       no terminal velocity (no gravity): u_t, Re_p, Fr_p and t* undefined");
            }
        }
        let c = &self.contact;
        let _ = writeln!(
            s,
            "contact      k_n = {:.4e} N/m, e = {}, mu = {}, k_t/k_n = {:.4}, gamma_t/gamma_n = {}, rolling mu_r = {}",
            c.normal_stiffness,
            c.restitution,
            c.friction,
            c.tangential_stiffness_ratio,
            c.tangential_damping_ratio,
            c.rolling_friction
        );
        let _ = writeln!(
            s,
            "time         t_c = {:.4e} s, dt = {:.4e} s = t_c/{:.1}, {} steps = {:.4e} s{}",
            self.contact_time,
            self.dem_step,
            self.contact_time / self.dem_step,
            self.steps,
            self.steps as f64 * self.dem_step,
            self.fluid
                .as_ref()
                .filter(|f| f.terminal_velocity.is_finite())
                .map(|f| format!(
                    " = {:.2} t*",
                    self.steps as f64 * self.dem_step * self.gravity.norm() / f.terminal_velocity
                ))
                .unwrap_or_default()
        );
    }

    fn write_dem(&self, s: &mut String) {
        let c = &self.contact;
        let d = self.particles.mean_diameter;
        let tangential = c.friction > 0.0 && c.tangential_stiffness_ratio > 0.0;
        let _ = writeln!(
            s,
            "  dem        normal spring-dashpot{}{}{}, Verlet skin {:.3} d",
            if tangential {
                " + tangential spring/slider (per-contact history)"
            } else {
                " (frictionless: no tangential history)"
            },
            if c.rolling_friction > 0.0 { " + rolling resistance" } else { "" },
            if self.domain.periodic.iter().any(|p| !p) { " + walls" } else { "" },
            self.skin / d
        );
        let _ = writeln!(s, "  gravity    {:?} m/s^2", self.gravity.as_slice());
    }

    /// The fluid, coupling and optional-model lines of a coupled scene.
    fn write_coupled(&self, s: &mut String) {
        let Some(c) = &self.coupling else { return };
        let d = self.particles.mean_diameter;
        let l = self.domain.length;
        let _ = writeln!(
            s,
            "  fluid      {}, {}x{}x{} cells of {:.3} d, PIMPLE {} outer / {} pressure correctors, fluid step {}{:.4e} s = {} DEM steps{}",
            match &c.fluid_solver {
                FluidChoice::Native => "native finite volume".to_string(),
                FluidChoice::OpenFoam { transport, timeout, interpolation, processes } => format!(
                    "OpenFOAM foamdemFoam co-simulation ({} exchange, {} momentum interpolation, {}, peer timeout {timeout} s, case in {})",
                    transport.name(),
                    interpolation.name(),
                    if *processes == 1 { "serial".to_string() } else { format!("{processes} processors (decomposePar, mpirun)") },
                    self.output.directory.join("openfoam").display(),
                ),
            },
            c.cells[0], c.cells[1], c.cells[2], l.x / c.cells[0] as f64 / d, c.fluid.outer_correctors, c.fluid.pressure_correctors,
            if c.courant.is_some() { "up to " } else { "" },
            c.substeps as f64 * self.dem_step, c.substeps,
            c.courant.map(|co| format!(", shortened to keep the gas Courant number near {co} (set from the velocity at the start of each step, so it can end the step a little above)")).unwrap_or_default()
        );
        let _ = writeln!(
            s,
            "  coupling   {:?}: {} kernel, drag {} ({}), mixture-weight pressure split{}",
            c.mode,
            c.kernel,
            self.fluid.as_ref().map(|f| f.drag_law.name).unwrap_or("?"),
            if c.drag_update_interval == 1 {
                "beta at every DEM step".to_string()
            } else {
                format!(
                    "gas at the particles and beta every {} DEM steps and at each fluid step",
                    c.drag_update_interval
                )
            },
            if c.mode.collisions() { "" } else { ", no collisions" }
        );
        let mut on = Vec::new();
        let mut off = vec![];
        match self.fluid.as_ref().and_then(|f| f.filtered.as_ref()) {
            Some(fs) => on.push(format!(
                "filtered drag correction {} on {} ({}), filter {} cell(s)",
                fs.model,
                self.fluid.as_ref().map(|f| f.drag_law.name).unwrap_or("?"),
                fs.coefficients_file
                    .as_ref()
                    .map(|p| format!("coefficients from {}", p.display()))
                    .unwrap_or_else(|| "published coefficients".into()),
                fs.filter_size_in_cells
            )),
            None => off.push("filtered drag correction"),
        }
        if c.hydrodynamic_torque {
            on.push("hydrodynamic torque (Dennis et al. C_R; reaction on the gas neglected)".to_string());
        } else {
            off.push("hydrodynamic torque");
        }
        match &c.fluctuating_drag {
            Some(fd) => on.push(format!(
                "fluctuating drag (Ornstein-Uhlenbeck, {} x |mean drag|, correlation time {:.3e} s, seed {})",
                fd.relative_intensity, fd.correlation_time, fd.seed
            )),
            None => off.push("fluctuating drag"),
        }
        for o in on {
            let _ = writeln!(s, "  ON         {o}");
        }
        let _ = writeln!(s, "  off        {} (not requested)", off.join(", "));
    }

    fn write_output(&self, s: &mut String) {
        let _ = writeln!(
            s,
            "  output     {} (series every {:.3e} s{})",
            self.output.directory.display(),
            self.output.series_interval,
            self.output.vtk_interval.map(|v| format!(", VTK every {v:.3e} s")).unwrap_or_else(|| ", no VTK".into())
        );
    }

    fn write_memory(&self, s: &mut String) {
        let n = self.particle_count();
        let m = self.memory_estimate();
        let mut parts = vec![format!("DEM {:.1} MB ({:.0} bytes/particle)", m.dem / 1e6, m.dem / n.max(1) as f64)];
        if let Some(c) = &self.coupling {
            let cells = (c.cells[0] * c.cells[1] * c.cells[2]) as f64;
            parts.push(format!(
                "gas {:.1} MB ({:.0} bytes/cell{})",
                m.fluid / 1e6,
                m.fluid / cells,
                if matches!(c.fluid_solver, FluidChoice::OpenFoam { .. }) {
                    "; OpenFOAM's own process not counted"
                } else {
                    ""
                }
            ));
            parts.push(format!("coupling {:.1} MB", m.coupling / 1e6));
        }
        if self.filter.is_some() {
            parts.push(format!("filter {:.1} MB", m.filter / 1e6));
        }
        if m.output > 0.0 {
            parts.push(format!("output buffers {:.1} MB while writing", m.output / 1e6));
        }
        let _ = writeln!(s, "memory       about {:.1} MB: {}", m.total() / 1e6, parts.join(", "));
    }
}
