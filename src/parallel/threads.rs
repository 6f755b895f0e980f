//! Processes as threads of one process: the same messages as MPI over channels, so the
//! decomposition runs (and is tested) on any machine, with or without MPI.

use super::{Communicator, Tag};
use std::cell::RefCell;
use std::collections::{HashMap, VecDeque};
use std::sync::mpsc::{channel, Receiver, Sender};
use std::time::Duration;

type Message = (usize, Tag, Vec<u8>);
/// Messages that arrived before they were asked for, by (from, tag), oldest first.
type Pending = HashMap<(usize, Tag), VecDeque<Vec<u8>>>;

pub struct ThreadComm {
    rank: usize,
    to: Vec<Sender<Message>>,
    inbox: Receiver<Message>,
    /// arrived, not yet asked for, by (from, tag) in arrival order
    pending: RefCell<Pending>,
}

/// How long a receive waits before it decides the sender is gone.
const PATIENCE: Duration = Duration::from_secs(120);

impl ThreadComm {
    fn receive(&self, from: usize, tag: Tag) -> Vec<u8> {
        loop {
            if let Some(m) = self.pending.borrow_mut().get_mut(&(from, tag)).and_then(VecDeque::pop_front) {
                return m;
            }
            match self.inbox.recv_timeout(PATIENCE) {
                Ok((f, t, bytes)) => self.pending.borrow_mut().entry((f, t)).or_default().push_back(bytes),
                Err(e) => panic!("rank {}: no message from rank {from} ({tag:?}): {e}", self.rank),
            }
        }
    }
}

impl Communicator for ThreadComm {
    fn rank(&self) -> usize {
        self.rank
    }
    fn size(&self) -> usize {
        self.to.len()
    }
    fn exchange(&self, outgoing: Vec<(usize, Tag, Vec<u8>)>, incoming: &[(usize, Tag)]) -> Vec<Vec<u8>> {
        for (to, tag, bytes) in outgoing {
            // a closed channel means that rank has stopped; its silence is reported below
            let _ = self.to[to].send((self.rank, tag, bytes));
        }
        incoming.iter().map(|&(from, tag)| self.receive(from, tag)).collect()
    }
    fn all_gather(&self, bytes: Vec<u8>) -> Vec<Vec<u8>> {
        let n = self.size();
        let outgoing = (0..n).filter(|&r| r != self.rank).map(|r| (r, Tag::Gather, bytes.clone())).collect();
        let incoming: Vec<(usize, Tag)> = (0..n).filter(|&r| r != self.rank).map(|r| (r, Tag::Gather)).collect();
        let mut got = self.exchange(outgoing, &incoming).into_iter();
        (0..n).map(|r| if r == self.rank { bytes.clone() } else { got.next().expect("one per rank") }).collect()
    }
}

/// Run `f` on `n` ranks, one thread each, and return their results in rank order.
pub fn run_ranks<R: Send>(n: usize, f: impl Fn(&ThreadComm) -> R + Sync) -> Vec<R> {
    run_ranks_threaded(n, 1, f)
}

/// As [`run_ranks`], each rank with a rayon pool of `threads` of its own, as an MPI
/// process has: a rank's team region can then wait for another rank's message without
/// holding threads that rank needs (the native gas spread over processes does).
pub fn run_ranks_threaded<R: Send>(n: usize, threads: usize, f: impl Fn(&ThreadComm) -> R + Sync) -> Vec<R> {
    assert!(n >= 1 && threads >= 1);
    let (senders, receivers): (Vec<_>, Vec<_>) = (0..n).map(|_| channel::<Message>()).unzip();
    std::thread::scope(|scope| {
        let handles: Vec<_> = receivers
            .into_iter()
            .enumerate()
            .map(|(rank, inbox)| {
                let (f, to) = (&f, senders.clone());
                scope.spawn(move || {
                    let pool =
                        rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("a rank's thread pool");
                    pool.install(move || {
                        let comm = ThreadComm { rank, to, inbox, pending: RefCell::new(HashMap::new()) };
                        f(&comm)
                    })
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().expect("a rank panicked")).collect()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The tree sum on 1 to 7 ranks: integers (exact in any order) give the exact total,
    /// and values whose sum rounds give every rank the same bits.
    #[test]
    fn tree_sums_are_exact_and_the_same_on_every_rank() {
        for n in 1..=7 {
            let out = run_ranks(n, |c| {
                let r = c.rank() as f64;
                c.sum(&[r, r * r, 0.1 * (r + 1.0), 1.0 / (r + 3.0)])
            });
            let exact = |f: fn(f64) -> f64| (0..n).map(|r| f(r as f64)).sum::<f64>();
            for got in &out {
                assert_eq!(got[0], exact(|r| r), "{n} ranks");
                assert_eq!(got[1], exact(|r| r * r), "{n} ranks");
                assert!((got[2] - 0.1 * exact(|r| r + 1.0)).abs() < 1e-15, "{n} ranks: {got:?}");
                assert_eq!(got[2].to_bits(), out[0][2].to_bits(), "{n} ranks");
                assert_eq!(got[3].to_bits(), out[0][3].to_bits(), "{n} ranks");
            }
        }
    }

    #[test]
    fn sums_and_maxima_reach_every_rank_and_messages_keep_their_tags() {
        let out = run_ranks(3, |c| {
            let s = c.sum(&[c.rank() as f64, 1.0]);
            let m = c.max(&[c.rank() as f64]);
            let up = (c.rank() + 1) % 3;
            let down = (c.rank() + 2) % 3;
            let got = c.exchange(
                vec![(up, Tag::HaloDown, vec![c.rank() as u8]), (down, Tag::GhostsDown, vec![10 + c.rank() as u8])],
                &[(up, Tag::GhostsDown), (down, Tag::HaloDown)],
            );
            (s, m, got)
        });
        for (r, (s, m, got)) in out.iter().enumerate() {
            assert_eq!(s, &vec![3.0, 3.0]);
            assert_eq!(m, &vec![2.0]);
            assert_eq!(got, &vec![vec![10 + ((r + 1) % 3) as u8], vec![((r + 2) % 3) as u8]]);
        }
    }
}
