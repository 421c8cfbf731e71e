//! Work done ahead on several threads and handed over in order (the render stage reads the next
//! frames from `sim/` on as many threads as it takes for the renderer never to wait), and how
//! many threads a stage gives to file work.

use std::sync::mpsc::{Receiver, sync_channel};
use std::thread::{Scope, ScopedJoinHandle};
use std::time::Instant;

/// Threads for each kind of file work beside a stage's compute (reading frames, encoding PNGs):
/// `PHYSSPLAT_FILE_THREADS` when it holds a number from 1 to 64, else a quarter of the CPUs this
/// process may use, 1 to 4.
pub fn file_threads() -> usize {
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    threads_for(std::env::var("PHYSSPLAT_FILE_THREADS").ok().as_deref(), cpus)
}

/// "1 thread", "3 threads": for logs.
pub fn threads_text(n: usize) -> String {
    if n == 1 { "1 thread".into() } else { format!("{n} threads") }
}

fn threads_for(setting: Option<&str>, cpus: usize) -> usize {
    let default = (cpus / 4).clamp(1, 4);
    let Some(text) = setting else { return default };
    match text.trim().parse::<usize>() {
        Ok(n @ 1..=64) => n,
        _ => {
            tracing::warn!(
                "PHYSSPLAT_FILE_THREADS={text:?} is not a number from 1 to 64; using {default}"
            );
            default
        }
    }
}

/// The results of one function over a list of items, computed ahead on their own threads and
/// taken in the items' order (as an iterator of results and the seconds each took).
pub struct InOrder<'scope, R> {
    lanes: Vec<Receiver<(R, f64)>>,
    threads: Vec<ScopedJoinHandle<'scope, ()>>,
    next: usize,
}

/// Starts `threads` threads in `scope` that compute `work` over `items`, item i on thread
/// i mod `threads`, each at most `depth` results ahead of the taker (so at most
/// `threads × (depth + 1)` results exist at once). A thread stops after its first error, or
/// when the taker is dropped.
pub fn in_order<'scope, 'env, T, R, E>(
    scope: &'scope Scope<'scope, 'env>,
    items: &[T],
    threads: usize,
    depth: usize,
    work: &'env (impl Fn(T) -> Result<R, E> + Sync),
) -> InOrder<'scope, Result<R, E>>
where
    T: Clone + Send + 'env,
    R: Send + 'scope,
    E: Send + 'scope,
{
    let threads = threads.clamp(1, items.len().max(1));
    let mut lanes = Vec::with_capacity(threads);
    let mut handles = Vec::with_capacity(threads);
    for lane in 0..threads {
        let (tx, rx) = sync_channel(depth);
        let mine: Vec<T> = items.iter().skip(lane).step_by(threads).cloned().collect();
        handles.push(scope.spawn(move || {
            for item in mine {
                let start = Instant::now();
                let result = work(item);
                let failed = result.is_err();
                if tx.send((result, start.elapsed().as_secs_f64())).is_err() || failed {
                    return;
                }
            }
        }));
        lanes.push(rx);
    }
    InOrder { lanes, threads: handles, next: 0 }
}

impl<R> Iterator for InOrder<'_, R> {
    type Item = (R, f64);

    /// The next item's result and the seconds its thread spent on it; `None` once every item
    /// was taken or the thread that had the next one stopped (after an error it handed over).
    /// A thread's panic is raised here.
    fn next(&mut self) -> Option<(R, f64)> {
        if self.lanes.is_empty() {
            return None;
        }
        let lane = self.next % self.lanes.len();
        self.next += 1;
        match self.lanes[lane].recv() {
            Ok(r) => Some(r),
            Err(_) => {
                self.hang_up();
                None
            }
        }
    }
}

impl<R> InOrder<'_, R> {
    /// The threads that work ahead.
    pub fn threads(&self) -> usize {
        self.lanes.len()
    }

    /// Stops the threads at their next hand-over, waits for them and raises a panic of theirs.
    fn hang_up(&mut self) {
        self.lanes.clear();
        for t in std::mem::take(&mut self.threads) {
            if let Err(panic) = t.join() {
                std::panic::resume_unwind(panic);
            }
        }
    }
}

impl<R> Drop for InOrder<'_, R> {
    fn drop(&mut self) {
        if std::thread::panicking() {
            self.lanes.clear();
        } else {
            self.hang_up();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn file_threads_are_a_quarter_of_the_cpus_unless_set() {
        let cases = [
            (None, 1, 1),
            (None, 2, 1),
            (None, 8, 2),
            (None, 16, 4),
            (None, 128, 4),
            (Some("3"), 2, 3),
            (Some(" 64 "), 2, 64),
            (Some("0"), 8, 2),
            (Some("65"), 8, 2),
            (Some("many"), 16, 4),
        ];
        for (setting, cpus, want) in cases {
            assert_eq!(threads_for(setting, cpus), want, "{setting:?} on {cpus} CPUs");
        }
    }

    #[test]
    fn results_come_in_item_order_whatever_order_the_threads_finish_in() {
        let items: Vec<u32> = (0..23).collect();
        // Later items on some threads finish first: each waits a little less than the last.
        let work = |i: u32| -> Result<u32, ()> {
            std::thread::sleep(std::time::Duration::from_micros(u64::from(23 - i) * 50));
            Ok(i * i)
        };
        for threads in [1, 2, 3, 7, 40] {
            std::thread::scope(|scope| {
                let mut ahead = in_order(scope, &items, threads, 1, &work);
                assert_eq!(ahead.threads(), threads.min(items.len()));
                let got: Vec<u32> = ahead.by_ref().map(|(r, _)| r.unwrap()).collect();
                assert_eq!(got, items.iter().map(|i| i * i).collect::<Vec<_>>(), "{threads}");
            });
        }
    }

    #[test]
    fn an_error_is_handed_over_in_its_place_and_its_thread_stops() {
        let items: Vec<u32> = (0..12).collect();
        let done = std::sync::atomic::AtomicU32::new(0);
        let work = |i: u32| -> Result<u32, String> {
            done.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            if i == 4 { Err(format!("item {i}")) } else { Ok(i) }
        };
        std::thread::scope(|scope| {
            let mut ahead = in_order(scope, &items, 3, 1, &work);
            for i in 0..4 {
                assert_eq!(ahead.next().unwrap().0, Ok(i));
            }
            assert_eq!(ahead.next().unwrap().0, Err("item 4".to_string()));
            // Item 4's thread (items 1, 4, 7, 10) stopped there: item 7 never comes.
            assert_eq!(ahead.next().unwrap().0, Ok(5));
            assert_eq!(ahead.next().unwrap().0, Ok(6));
            assert!(ahead.next().is_none());
        });
        assert!(done.load(std::sync::atomic::Ordering::Relaxed) < 12);
    }

    #[test]
    fn dropping_the_taker_stops_the_threads_early() {
        let items: Vec<u32> = (0..1000).collect();
        let done = std::sync::atomic::AtomicU32::new(0);
        let work = |i: u32| -> Result<u32, ()> {
            done.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            Ok(i)
        };
        std::thread::scope(|scope| {
            let mut ahead = in_order(scope, &items, 2, 1, &work);
            assert_eq!(ahead.next().unwrap().0, Ok(0));
        });
        // Each thread holds at most its channel's one and the one it was handing over.
        assert!(done.load(std::sync::atomic::Ordering::Relaxed) <= 2 * 3);
    }

    #[test]
    #[should_panic(expected = "the work panicked")]
    fn a_panic_in_the_work_reaches_the_taker() {
        let items = [0u32, 1, 2];
        let work = |i: u32| -> Result<u32, ()> {
            if i == 1 {
                panic!("the work panicked");
            }
            Ok(i)
        };
        std::thread::scope(|scope| {
            let mut ahead = in_order(scope, &items, 2, 1, &work);
            ahead.by_ref().for_each(drop);
        });
    }
}
