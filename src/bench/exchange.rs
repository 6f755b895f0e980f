//! `foamdem bench exchange`: the round trip of one coupling step through the OpenFOAM
//! exchange (eps, K, S out; U, grad p, p_dyn back) with an echo peer in a separate process
//! (`foamdem bench exchange-peer`, hidden), so the transport and the process boundary are
//! timed without the OpenFOAM solve.

use crate::fluid::openfoam::exchange::{Exchange, FileExchange, ShmExchange, Side, Transport};
use crate::fluid::openfoam::wire::{Kind, Message};
use std::path::Path;
use std::time::{Duration, Instant};

#[derive(Clone, Debug, serde::Serialize)]
pub struct ExchangeBenchResult {
    pub benchmark: &'static str,
    pub transport: &'static str,
    pub cells: usize,
    pub round_trips: usize,
    /// bytes sent and received per step
    pub bytes_per_step: usize,
    pub mean_us: f64,
    pub median_us: f64,
    pub p99_us: f64,
}

fn open(transport: Transport, address: &Path, side: Side, cells: usize) -> Result<Box<dyn Exchange>, String> {
    let t = Duration::from_secs(60);
    Ok(match (transport, side) {
        (Transport::File, s) => Box::new(FileExchange::new(address, s, t)?),
        (Transport::Shm, Side::Foamdem) => Box::new(ShmExchange::create(address, cells, 0, t)?),
        (Transport::Shm, Side::Fluid) => Box::new(ShmExchange::open(address, t)?),
    })
}

/// The echo peer: answers every step with a state of 7 values per cell until Stop.
pub fn peer(transport: Transport, address: &Path, cells: usize) -> Result<(), String> {
    let mut x = open(transport, address, Side::Fluid, cells)?;
    let parent = std::os::unix::process::parent_id();
    let mut alive = || {
        if std::os::unix::process::parent_id() != parent {
            Err("the benchmark process is gone".to_string())
        } else {
            Ok(())
        }
    };
    let mut state = Message::new(Kind::State, 0, cells, "U3,gradp3,p", vec![0.5; 7 * cells]);
    let mut m = Message::new(Kind::Stop, 0, 0, "", vec![]);
    loop {
        x.receive_into(&mut alive, &mut m)?;
        if m.kind == Kind::Stop {
            return Ok(());
        }
        state.step = m.step;
        state.data[0] = m.data[0];
        x.send(&state)?;
    }
}

pub fn run(cells: usize, transport: Transport, round_trips: usize) -> Result<ExchangeBenchResult, String> {
    let dir = tempfile::tempdir().map_err(|e| e.to_string())?;
    let address = match transport {
        Transport::File => dir.path().join("exchange"),
        Transport::Shm => {
            let base =
                if Path::new("/dev/shm").is_dir() { Path::new("/dev/shm").to_path_buf() } else { dir.path().into() };
            base.join(format!("foamdem-bench-{}.shm", std::process::id()))
        }
    };
    let mut x = open(transport, &address, Side::Foamdem, cells)?;
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let mut child = std::process::Command::new(exe)
        .args(["bench", "exchange-peer", "--transport", transport.name(), "--cells", &cells.to_string(), "--address"])
        .arg(&address)
        .spawn()
        .map_err(|e| e.to_string())?;
    let mut m = Message::new(Kind::Step, 0, cells, "eps,K,S3", vec![0.9; 5 * cells]);
    let mut times = Vec::with_capacity(round_trips);
    let mut r = Message::new(Kind::Stop, 0, 0, "", vec![]);
    let warmup = 20;
    for step in 0..round_trips + warmup {
        m.step = step as u64 + 1;
        let t0 = Instant::now();
        x.send(&m)?;
        let mut alive = || match child.try_wait() {
            Ok(Some(s)) => Err(format!("echo peer exited ({s})")),
            _ => Ok(()),
        };
        x.receive_into(&mut alive, &mut r)?;
        if r.step != m.step {
            return Err(format!("echo of step {} came back as step {}", m.step, r.step));
        }
        if step >= warmup {
            times.push(t0.elapsed().as_secs_f64() * 1e6);
        }
    }
    x.send(&Message::new(Kind::Stop, 0, cells, "", vec![]))?;
    let _ = child.wait();
    times.sort_by(|a, b| a.total_cmp(b));
    Ok(ExchangeBenchResult {
        benchmark: "exchange",
        transport: transport.name(),
        cells,
        round_trips,
        bytes_per_step: 2 * 128 + 12 * cells * 8,
        mean_us: times.iter().sum::<f64>() / times.len() as f64,
        median_us: times[times.len() / 2],
        p99_us: times[(times.len() * 99 / 100).min(times.len() - 1)],
    })
}
