//! The two passes of a DEM step over a block of chunks: the contact stage (each contact
//! once, forces recorded for both particles) and the integration stage (gather the records,
//! kick, drift), and the force kick that runs both. The hot kernels of the DEM.

use super::*;

/// The step's particle update, in two stages per neighbour-list chunk: [`contact_pass`]
/// evaluates every contact once (half list) and records the forces on both particles in
/// the owning chunk; [`integrate_pass`] gathers each particle's forces, kicks its velocity
/// into the `_prev` buffers and drifts it. Both read everyone's current state and write
/// only their own chunk's data; [`passes`] runs them per block of chunks, in parallel.
#[allow(clippy::too_many_arguments)]
pub(super) fn force_kick(
    particles: &mut Particles,
    neighbors: &mut neighbor::NeighborList,
    domain: &Domain,
    law: &ContactLaw,
    rolling: Option<&RollingResistance>,
    gravity: Vector3<f64>,
    kick: f64,
    dt: f64,
    drift_dt: f64,
    fluid: Option<&GasView>,
    collisions: bool,
    in_place: bool,
    owned: Option<&[bool]>,
) -> (ContactStats, f64) {
    let Particles {
        id,
        position: x_other,
        position_next: position,
        velocity,
        angular_velocity,
        velocity_prev,
        angular_velocity_prev,
        radius,
        inv_mass,
        ..
    } = particles;
    let (position, velocity, spin) =
        (ChunkCell::from_mut(position), ChunkCell::from_mut(velocity), ChunkCell::from_mut(angular_velocity));
    let out = if in_place {
        Out { velocity, spin, position }
    } else {
        Out {
            velocity: ChunkCell::from_mut(velocity_prev),
            spin: ChunkCell::from_mut(angular_velocity_prev),
            position: ChunkCell::from_mut(x_other),
        }
    };
    let counted = owned.map(|owned| Counted { owned, id });
    let state = State { position, velocity, spin, radius, inv_mass, counted };
    let step =
        Kick { gravity, kick, drift_dt, dt, gate: neighbor::Gate::new(neighbors), in_place, skin: neighbors.skin() };
    let chunks = &mut neighbors.chunks;
    let (t, max_speed2) = for_periodic!(
        domain.periodic,
        passes,
        [],
        (chunks, &state, out, domain, law, rolling, &step, fluid, collisions)
    );
    (t.stats(), max_speed2.sqrt())
}

/// Where the integration stage writes (slot order): the `_prev` velocity buffers and the
/// other position buffer, or the state itself in place (see [`cells`]).
#[derive(Clone, Copy)]
pub(super) struct Out<'a> {
    pub(super) velocity: &'a [Cell3],
    pub(super) spin: &'a [Cell3],
    pub(super) position: &'a [Cell3],
}

type Cell3 = ChunkCell<Vector3<f64>>;

impl<'a> Out<'a> {
    /// The part of chunk `ci`.
    pub(super) fn chunk(&self, ci: usize) -> ChunkOut<'a> {
        let n = self.velocity.len();
        let range = (ci * CHUNK).min(n)..((ci + 1) * CHUNK).min(n);
        ChunkOut {
            velocity: &self.velocity[range.clone()],
            spin: &self.spin[range.clone()],
            position: &self.position[range],
        }
    }
}

/// Both passes for one combination of periodic axes: the merged contact tally and the
/// largest new speed squared.
#[allow(clippy::too_many_arguments)]
pub(super) fn passes<const PX: bool, const PY: bool, const PZ: bool>(
    chunks: &mut [Chunk],
    state: &State,
    out: Out,
    domain: &Domain,
    law: &ContactLaw,
    rolling: Option<&RollingResistance>,
    step: &Kick,
    fluid: Option<&GasView>,
    collisions: bool,
) -> (ChunkTally, f64) {
    let mut t = ChunkTally::default();
    if !collisions {
        return (t, integrate_selected::<PX, PY, PZ>(out, None, |_| true, state, domain, step, fluid));
    }
    // Blocks of consecutive chunks, one task each: a chunk is integrated right after its
    // contacts while its particles are in cache, if every chunk that sends it reactions
    // (all lower) is in the same block, hence done; the others wait for a second pass.
    // Either way a chunk's result depends only on the records, not on the blocks, so the
    // blocks may follow the thread count.
    let n_chunks = chunks.len();
    let n_blocks = (rayon::current_num_threads() * BLOCKS_PER_THREAD).clamp(1, n_chunks.max(1));
    let per_block = n_chunks.div_ceil(n_blocks).max(1);
    let blocks: Vec<(Vec<ChunkTally>, Vec<usize>, f64)> = chunks
        .par_chunks_mut(per_block)
        .enumerate()
        .map_init(
            || (Vec::new(), Scratch::new()),
            |(hits, scratch), (b, block)| {
                let base = b * per_block;
                let mut tallies = Vec::with_capacity(block.len());
                let mut deferred = Vec::new();
                let mut max_speed2 = 0.0f64;
                for k in 0..block.len() {
                    let (done, rest) = block.split_at_mut(k);
                    let chunk = &mut rest[0];
                    tallies.push(contact_pass::<PX, PY, PZ>(chunk, hits, state, domain, law, rolling, step));
                    let chunk = &*chunk;
                    if chunk.sources.iter().all(|&src| src as usize >= base) {
                        let done = &*done;
                        let source = |src: usize| &done[src - base];
                        let m = integrate_pass::<PX, PY, PZ, _>(
                            base + k,
                            out.chunk(base + k),
                            Some(chunk),
                            source,
                            scratch,
                            state,
                            domain,
                            step,
                            fluid,
                        );
                        max_speed2 = max_speed2.max(m);
                    } else {
                        deferred.push(base + k);
                    }
                }
                (tallies, deferred, max_speed2)
            },
        )
        .collect();
    let mut is_deferred = vec![false; n_chunks];
    let mut max_speed2 = 0.0f64;
    for (tallies, deferred, m) in &blocks {
        for c in tallies {
            t.merge(c);
        }
        for &d in deferred {
            is_deferred[d] = true;
        }
        max_speed2 = max_speed2.max(*m);
    }
    if is_deferred.contains(&true) {
        let selected = |ci: usize| is_deferred[ci];
        let m = integrate_selected::<PX, PY, PZ>(out, Some(chunks), selected, state, domain, step, fluid);
        max_speed2 = max_speed2.max(m);
    }
    (t, max_speed2)
}

/// [`integrate_pass`] of the chunks `selected` picks, in parallel, their records read from
/// `chunks` (`None`: no contacts); the largest new speed squared.
#[allow(clippy::too_many_arguments)]
pub(super) fn integrate_selected<const PX: bool, const PY: bool, const PZ: bool>(
    out: Out,
    chunks: Option<&[Chunk]>,
    selected: impl Fn(usize) -> bool + Sync + Send,
    state: &State,
    domain: &Domain,
    step: &Kick,
    fluid: Option<&GasView>,
) -> f64 {
    (0..out.velocity.len().div_ceil(CHUNK))
        .into_par_iter()
        .filter(|&ci| selected(ci))
        .map_init(Scratch::new, |scratch, ci| {
            let (chunk, all) = match chunks {
                Some(all) => (Some(&all[ci]), all),
                None => (None, &[][..]),
            };
            let out = out.chunk(ci);
            integrate_pass::<PX, PY, PZ, _>(ci, out, chunk, |src| &all[src], scratch, state, domain, step, fluid)
        })
        .reduce(|| 0.0, f64::max)
}

/// Everyone's state at the force evaluation (slot order), read by both passes.
pub(super) struct State<'a> {
    pub(super) position: &'a [Cell3],
    pub(super) velocity: &'a [Cell3],
    pub(super) spin: &'a [Cell3],
    pub(super) radius: &'a [f64],
    pub(super) inv_mass: &'a [f64],
    /// under a domain decomposition: the contacts this process counts in its statistics
    pub(super) counted: Option<Counted<'a>>,
}

/// Which contacts a process of a domain decomposition counts, so that the statistics
/// summed over the processes count every contact once: a pair where its lower-id particle
/// is owned (the other may be a ghost copy), a wall contact where its particle is owned.
#[derive(Clone, Copy)]
pub(super) struct Counted<'a> {
    pub(super) owned: &'a [bool],
    pub(super) id: &'a [u32],
}

impl Counted<'_> {
    #[inline]
    fn pair(&self, i: usize, j: usize) -> bool {
        self.owned[if self.id[i] < self.id[j] { i } else { j }]
    }
}

/// What the integrate pass writes: one chunk's new velocities, spins and positions.
pub(super) struct ChunkOut<'a> {
    pub(super) velocity: &'a [Cell3],
    pub(super) spin: &'a [Cell3],
    pub(super) position: &'a [Cell3],
}

pub(super) struct Kick {
    pub(super) gravity: Vector3<f64>,
    /// velocity step (s)
    pub(super) kick: f64,
    /// position step (s)
    pub(super) drift_dt: f64,
    /// spring step (s)
    pub(super) dt: f64,
    /// which entries the contact stage may skip
    pub(super) gate: neighbor::Gate,
    /// the integration writes over the state it reads
    pub(super) in_place: bool,
    /// the list's skin (m): particles farther than this from every periodic face at the
    /// build stay inside the box while the drift stays below it
    pub(super) skin: f64,
}

/// One chunk's summed contact forces and torques while it is integrated; entries are
/// zero unless listed in `touched` (in the order of their first contribution), and reset
/// after use, so the buffer is never cleared whole.
pub(super) struct Scratch {
    pub(super) force: Vec<Vector3<f64>>,
    pub(super) torque: Vec<Vector3<f64>>,
    pub(super) is_touched: Vec<bool>,
    pub(super) touched: Vec<u16>,
}

impl Scratch {
    pub(super) fn new() -> Self {
        Self {
            force: vec![Vector3::zeros(); CHUNK],
            torque: vec![Vector3::zeros(); CHUNK],
            is_touched: vec![false; CHUNK],
            touched: Vec::with_capacity(CHUNK),
        }
    }

    #[inline(always)]
    pub(super) fn add(&mut self, local: usize, c: &Contribution) {
        self.force[local] += c.force;
        self.torque[local] += c.torque;
        if !self.is_touched[local] {
            self.is_touched[local] = true;
            self.touched.push(local as u16);
        }
    }
}

/// A list entry found in contact by the detection phase of [`contact_pass`]. The particle
/// and the entry follow from `index` (through the offsets and the list), but looking them
/// up again in the contact loop measured slower than carrying them here.
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct Hit {
    /// the entry's particle, local to the chunk
    pub(super) local: u32,
    /// the entry's index in the chunk's list
    pub(super) index: u32,
    /// the entry
    pub(super) entry: u32,
    /// the entry's spring slot before the step
    pub(super) slot: u32,
}

/// Blocks of chunks per thread in the fused contact-and-integrate pass: more balance the
/// load, fewer leave fewer chunks to the second pass.
pub(super) const BLOCKS_PER_THREAD: usize = 1;

/// How many contacts ahead the contact loop prefetches the partner's velocity and spin.
pub(super) const PREFETCH_AHEAD: usize = 4;

/// A hint to bring the cache line holding `value` into cache; no effect on the result.
#[inline(always)]
pub(super) fn prefetch<T>(value: &T) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch never faults and changes no state the program can observe
    #[allow(unused_unsafe)]
    unsafe {
        use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
        _mm_prefetch::<_MM_HINT_T0>(value as *const T as *const i8);
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = value;
}

/// The signed separation from wall entry `entry` along its axis: x (low wall) or x - L
/// (high wall); the particle touches it when its magnitude is below the radius.
#[inline(always)]
pub(super) fn wall_gap(domain: &Domain, entry: u32, x: &Vector3<f64>) -> f64 {
    let w = (entry - WALL_BASE) as usize;
    let axis = w / 2;
    if w.is_multiple_of(2) {
        x[axis]
    } else {
        x[axis] - domain.length[axis]
    }
}

/// Every contact of the chunk's entries, evaluated once: the force and torque on each of
/// its particles (one record per touching particle, after the reactions of the lower
/// partners in the chunk) and the reactions on the partners, into the chunk's `own` and
/// `outgoing` records; the springs advance by `dt`.
///
/// Two phases: detection runs over every entry without a data-dependent branch (an entry
/// in contact is appended by writing it and advancing the count by the test's result),
/// and the contact laws then run over the few entries in contact, the partner's state
/// prefetched a few contacts ahead. Most entries are not in contact, so a branch on the
/// test would be mispredicted at every contact, and the partner's velocity and spin are
/// rarely in cache.
#[allow(clippy::too_many_arguments)]
#[inline(never)]
pub(super) fn contact_pass<const PX: bool, const PY: bool, const PZ: bool>(
    chunk: &mut Chunk,
    hits: &mut Vec<Hit>,
    s: &State,
    domain: &Domain,
    law: &ContactLaw,
    rolling: Option<&RollingResistance>,
    step: &Kick,
) -> ChunkTally {
    let dt = step.dt;
    let gate = step.gate;
    let mut tally = ChunkTally::default();
    let Chunk { start, offsets, neighbors, history_slot, history, history_next, own, outgoing, gate: gates, .. } =
        chunk;
    if gates.len() + 1 != offsets.len() {
        // after a restore: test everything once
        gates.clear();
        gates.resize(offsets.len().saturating_sub(1), 0);
    }
    let start = *start;
    let n_local = offsets.len().saturating_sub(1);
    let end = start + n_local;
    own.clear();
    outgoing.clear();
    history_next.clear();

    // detection
    // the buffer only grows: every slot below the count is written before it is read
    if hits.len() < neighbors.len() {
        hits.resize(neighbors.len(), Hit::default());
    }
    let mut n_hits = 0usize;
    let (position, radius) = (s.position, s.radius);
    // The particles due for a test, gathered branch-free first: the others (most of them)
    // have no pair that can touch yet, and their spring slots are NO_HISTORY since their
    // last test. Which particles are due is random, so a branch per particle mispredicts
    // often; at phi 0.1 this pass took a third of the step with that branch.
    assert!(n_local <= CHUNK);
    let mut due = [0u16; CHUNK];
    let mut n_due = 0usize;
    for (local, &g) in gates[..n_local].iter().enumerate() {
        // n_due <= local < CHUNK
        due[n_due] = local as u16;
        n_due += (g <= gate.now) as usize;
    }
    for &local in &due[..n_due] {
        let local = local as usize;
        let i = start + local;
        let (e0, e1) = (offsets[local] as usize, offsets[local + 1] as usize);
        let (xi, ri) = (position[i].get(), radius[i]);
        let mut next = u16::MAX;
        let entries = neighbors[e0..e1].iter().zip(history_slot[e0..e1].iter_mut());
        for (e, (&entry, slot)) in entries.enumerate() {
            let (d2, reach) = if entry < IMAGE {
                let j = entry as usize;
                ((xi - position[j].get()).norm_squared(), ri + radius[j])
            } else if entry < WALL_BASE {
                let j = (entry - IMAGE) as usize;
                (domain.min_image_fixed::<PX, PY, PZ>(xi - position[j].get()).norm_squared(), ri + radius[j])
            } else {
                let gap = wall_gap(domain, entry, &xi);
                (gap * gap, ri)
            };
            // n_hits <= entries seen so far < hits.len()
            hits[n_hits] = Hit { local: local as u32, index: (e0 + e) as u32, entry, slot: *slot };
            n_hits += (d2 < reach * reach) as usize;
            *slot = NO_HISTORY;
            next = next.min(gate.threshold(d2, reach));
        }
        gates[local] = next;
    }
    let hits = &hits[..n_hits];

    // the contact laws
    let friction = law.params.friction > 0.0;
    let mut current = u32::MAX;
    let (mut f, mut t) = (Vector3::zeros(), Vector3::zeros());
    for h in 0..hits.len() {
        if let Some(ahead) = hits.get(h + PREFETCH_AHEAD) {
            if let Some(j) = neighbor::partner(ahead.entry) {
                prefetch(&s.velocity[j]);
                prefetch(&s.spin[j]);
            }
        }
        let Hit { local, index, entry, slot } = hits[h];
        if local != current {
            if current != u32::MAX {
                own.push(Contribution { slot: start as u32 + current, force: f, torque: t });
            }
            current = local;
            (f, t) = (Vector3::zeros(), Vector3::zeros());
        }
        let i = start + local as usize;
        let (xi, ri, vi, wi, mi) =
            (s.position[i].get(), s.radius[i], s.velocity[i].get(), s.spin[i].get(), s.inv_mass[i]);
        let partner = neighbor::partner(entry);
        let kin = match partner {
            Some(j) => PairKinematics {
                separation: if entry < IMAGE {
                    xi - s.position[j].get()
                } else {
                    domain.min_image_fixed::<PX, PY, PZ>(xi - s.position[j].get())
                },
                radius_i: ri,
                radius_j: s.radius[j],
                inv_mass_i: mi,
                inv_mass_j: s.inv_mass[j],
                velocity_i: vi,
                velocity_j: s.velocity[j].get(),
                spin_i: wi,
                spin_j: s.spin[j].get(),
            },
            None => {
                let w = (entry - WALL_BASE) as usize;
                let mut separation = Vector3::zeros();
                separation[w / 2] = wall_gap(domain, entry, &xi);
                PairKinematics {
                    separation,
                    radius_i: ri,
                    radius_j: 0.0,
                    inv_mass_i: mi,
                    inv_mass_j: 0.0,
                    velocity_i: vi,
                    velocity_j: Vector3::zeros(),
                    spin_i: wi,
                    spin_j: Vector3::zeros(),
                }
            }
        };
        let dist = kin.separation.norm_squared().sqrt();
        let mut spring = if slot == NO_HISTORY { Vector3::zeros() } else { history[slot as usize] };
        let r = law.force(&kin, dist, &mut spring, dt);
        f += r.force_on_i;
        t += r.torque_on_i;
        let mut torque_j = r.torque_on_j;
        if let Some(roll) = rolling {
            let inv_ii = 2.5 * mi / (ri * ri);
            let inv_ij = if partner.is_none() { 0.0 } else { 2.5 * kin.inv_mass_j / (kin.radius_j * kin.radius_j) };
            // a couple opposing the relative spin: equal and opposite on the two
            let couple = roll.torque(ri, kin.radius_j, inv_ii, inv_ij, wi, kin.spin_j, r.normal_force, dt);
            t += couple;
            torque_j -= couple;
        }
        if friction {
            history_slot[index as usize] = history_next.len() as u32;
            history_next.push(spring);
        }
        let elastic = law.elastic_energy(r.overlap, &spring);
        match partner {
            None => {
                if s.counted.is_none_or(|c| c.owned[i]) {
                    tally.add_wall(r.overlap / ri, r.sliding, elastic)
                }
            }
            Some(j) => {
                if s.counted.is_none_or(|c| c.pair(i, j)) {
                    tally.add_pair(r.overlap, ri, kin.radius_j, r.sliding, elastic);
                }
                let c = Contribution { slot: j as u32, force: -r.force_on_i, torque: torque_j };
                if j < end {
                    own.push(c);
                } else {
                    outgoing.push(c);
                }
            }
        }
    }
    if current != u32::MAX {
        own.push(Contribution { slot: start as u32 + current, force: f, torque: t });
    }
    std::mem::swap(history, history_next);
    // the buffers for the next pass: push growth doubles, so keep what the contacts need
    // plus a margin rather than the largest count ever seen (memory per particle,
    // docs/benchmarks.md)
    neighbor::trim(history_next, history.len());
    let (n_own, n_out) = (own.len(), outgoing.len());
    neighbor::trim(own, n_own);
    neighbor::trim(outgoing, n_out);
    tally
}

/// Chunk `ci`: gather its particles' contact forces (the reactions sent by its source
/// chunks in ascending chunk order, then its own records, so the sums do not depend on
/// the threads), then kick (gravity, contacts, the gas) and drift. Returns the largest
/// new speed squared.
#[allow(clippy::too_many_arguments)]
#[inline(never)]
pub(super) fn integrate_pass<'c, const PX: bool, const PY: bool, const PZ: bool, F: Fn(usize) -> &'c Chunk>(
    ci: usize,
    out: ChunkOut,
    chunk: Option<&Chunk>,
    source: F,
    scratch: &mut Scratch,
    s: &State,
    domain: &Domain,
    step: &Kick,
    fluid: Option<&GasView>,
) -> f64 {
    let n_local = out.velocity.len();
    let start = ci * CHUNK;
    let own = start..start + n_local;
    if let Some(chunk) = chunk {
        debug_assert_eq!(chunk.start, start);
        for &src in &chunk.sources {
            for c in &source(src as usize).outgoing {
                if own.contains(&(c.slot as usize)) {
                    scratch.add(c.slot as usize - start, c);
                }
            }
        }
        for c in &chunk.own {
            scratch.add(c.slot as usize - start, c);
        }
    }
    // every array cut to the chunk's length, so the loops need no bounds checks
    let (pos_c, vel_c, spin_c) = (&s.position[own.clone()], &s.velocity[own.clone()], &s.spin[own.clone()]);
    let (rad_c, im_c) = (&s.radius[own.clone()], &s.inv_mass[own.clone()]);
    let (v_out, w_out, x_out) = (&out.velocity[..n_local], &out.spin[..n_local], &out.position[..n_local]);
    let kick = step.kick;
    let gravity_kick = step.gravity * kick;
    let faces = chunk.and_then(|c| c.near_face.as_deref());

    // the contact kicks of the touched particles, in place of their summed force and
    // torque: dv = F m^-1 dt, dw = T I^-1 dt; zero for everyone else
    for &local in &scratch.touched {
        let local = local as usize;
        let (ri, mi) = (rad_c[local], im_c[local]);
        scratch.force[local] *= mi * kick;
        scratch.torque[local] *= 2.5 * mi / (ri * ri) * kick;
    }
    let (dv, dw) = (&scratch.force[..n_local], &scratch.torque[..n_local]);
    let mut max_speed2 = 0.0f64;
    if let Some(fl) = fluid {
        // the gas: implicit drag, pressure gradient, extra force and torque, fused with the
        // contact kick and the drift in one sweep (the operations of separate sweeps, so
        // the same bits)
        let pull_c = fl.pulls(own.clone());
        let extra_c = fl.extra_force.map(|e| &e[own.clone()]);
        let torque_c = fl.torque.map(|t| &t[own]);
        for local in 0..n_local {
            let pull = &pull_c[local];
            let extra = extra_c.map(|e| e[local] * im_c[local]).unwrap_or_else(Vector3::zeros);
            let v = vel_c[local].get() + dv[local] + gravity_kick;
            let v = (v + (pull.acceleration + extra) * kick) * pull.damping;
            v_out[local].set(v);
            x_out[local].set(pos_c[local].get() + v * step.drift_dt);
            // a compare, not f64::max (whose NaN handling made this a serial chain, 13% of
            // the coupled step); the same result, NaN included (neither takes it)
            let speed2 = v.norm_squared();
            if speed2 > max_speed2 {
                max_speed2 = speed2;
            }
        }
        // spins: in place without a torque only the touched particles' change
        match torque_c {
            Some(tq) => {
                for local in 0..n_local {
                    let ri = rad_c[local];
                    let w = spin_c[local].get() + dw[local];
                    w_out[local].set(w + tq[local] * (2.5 * im_c[local] / (ri * ri) * kick));
                }
            }
            None if step.in_place => {
                for &local in &scratch.touched {
                    let local = local as usize;
                    w_out[local].set(spin_c[local].get() + dw[local]);
                }
            }
            None => {
                for local in 0..n_local {
                    w_out[local].set(spin_c[local].get() + dw[local]);
                }
            }
        }
    } else if step.in_place {
        // Only the touched particles change spin, and, without gravity, velocity: the
        // others' are left where they are, not read and written back. Bitwise the same as
        // the full sweep below (w + 0 = w, but for the sign of a zero).
        for &local in &scratch.touched {
            let local = local as usize;
            w_out[local].set(spin_c[local].get() + dw[local]);
            if gravity_kick == Vector3::zeros() {
                v_out[local].set(vel_c[local].get() + dv[local]);
            }
        }
        if gravity_kick != Vector3::zeros() {
            for local in 0..n_local {
                v_out[local].set(vel_c[local].get() + dv[local] + gravity_kick);
            }
        }
        // x += v dt coordinate by coordinate, one flat loop that vectorizes (the same
        // operations as the vector form, so the same bits); then the speeds
        debug_assert!(std::ptr::eq(x_out, pos_c) && std::ptr::eq(v_out, vel_c));
        // SAFETY: in place, the chunk's positions are written by this pass alone, and its
        // velocities are not written meanwhile (the spins and touched velocities are done
        // above); no other reference to the position cells is alive here
        let (x, v) = unsafe { (cells::coordinates_mut(x_out), cells::coordinates(v_out)) };
        let drift_dt = step.drift_dt;
        for (x, v) in x.iter_mut().zip(v) {
            *x += v * drift_dt;
        }
        for v in v_out {
            let speed2 = v.get().norm_squared();
            if speed2 > max_speed2 {
                max_speed2 = speed2;
            }
        }
    } else {
        // kick and drift in one sweep
        for local in 0..n_local {
            let v = vel_c[local].get() + dv[local] + gravity_kick;
            v_out[local].set(v);
            w_out[local].set(spin_c[local].get() + dw[local]);
            x_out[local].set(pos_c[local].get() + v * step.drift_dt);
            // a NaN speed is caught by the run's checks, not here
            let speed2 = v.norm_squared();
            if speed2 > max_speed2 {
                max_speed2 = speed2;
            }
        }
    }
    // The drifted positions, left unwrapped above, back into the box (bitwise what wrapping
    // each in the loop gives). Only those of the particles near a face at the build need
    // it: the others were a skin from every face and have moved at most the drift - unless
    // a step moved some particle so far that the drift nears the skin (a quarter of it to
    // spare for rounding), or the chunk has no such list (no neighbour list, a restored
    // one), or the gas moves everyone, when every one is wrapped.
    let wrap = |local: usize| x_out[local].set(domain.wrap_fixed::<PX, PY, PZ>(x_out[local].get()));
    match faces {
        Some(faces) if step.gate.drift + max_speed2.sqrt() * step.drift_dt <= 0.75 * step.skin => {
            faces.iter().for_each(|&local| wrap(local as usize))
        }
        _ => (0..n_local).for_each(wrap),
    }
    for &local in &scratch.touched {
        let local = local as usize;
        scratch.force[local] = Vector3::zeros();
        scratch.torque[local] = Vector3::zeros();
        scratch.is_touched[local] = false;
    }
    scratch.touched.clear();
    max_speed2
}
