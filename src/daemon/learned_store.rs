//! Where the learned planner's estimate persists (`planner.learned_state_file`,
//! `learned` planner only): loaded at start (the nominal prior when there is no
//! file yet; a file that does not fit the library stops the start-up rather than
//! being overwritten), saved after every measured primitive, and set aside when a
//! reload changes the primitives' nominal models (kept as
//! `<file>.before-reload-<unix seconds>`, not lost).
//!
//! The mission actor saves through [`LearnedStore::save_in_background`]: the
//! serialisation and the `fsync` (milliseconds, tens of them on a busy disk) run
//! on tokio's blocking pool, so the next decision never waits for the disk. Saves
//! land in the order they were asked for (an older estimate never overwrites a
//! newer one), a set-aside drops the saves still pending, and the actor's last
//! save at shutdown is synchronous.
//!
//! It owns only that file. A failed save or set-aside is logged and the estimate
//! in memory goes on; it must not decide anything about planning.

use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

use tracing::{info, warn};

use crate::config::Config;
use crate::planner::{LearnedModel, LearnedPriors, NominalModel, PlannerKind};

/// The learned estimate's file.
#[derive(Debug, Clone)]
pub struct LearnedStore {
    path: PathBuf,
    /// Held while the file is written, renamed or read; the number of the last
    /// save that landed (or was dropped by a set-aside).
    landed: Arc<Mutex<u64>>,
    /// The number of the last save asked for.
    asked: Arc<AtomicU64>,
}

impl PartialEq for LearnedStore {
    fn eq(&self, other: &Self) -> bool {
        self.path == other.path
    }
}
impl Eq for LearnedStore {}

impl LearnedStore {
    /// The store `config` asks for: only with the `learned` planner and a
    /// `learned_state_file` (resolved against the config's directory).
    pub fn for_config(config: &Config) -> Option<Self> {
        match (config.planner.kind, &config.planner.learned_state_file) {
            (PlannerKind::Learned, Some(f)) => Some(Self::at(config.resolve(f))),
            _ => None,
        }
    }

    pub fn at(path: PathBuf) -> Self {
        Self {
            path,
            landed: Arc::default(),
            asked: Arc::default(),
        }
    }

    /// The file's lock; a panic elsewhere that poisoned it does not stop saving.
    fn lock(&self) -> MutexGuard<'_, u64> {
        self.landed.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Saves a copy of the estimate on tokio's blocking pool and returns at once
    /// (call it from within the runtime). A save that finds a later one already
    /// landed does nothing.
    pub fn save_in_background(&self, model: LearnedModel) {
        let number = self.ask();
        let store = self.clone();
        tokio::task::spawn_blocking(move || store.land(number, &model));
    }

    /// Writes `model` now if a background save is still pending (at shutdown:
    /// the last estimate lands before the process ends); whether it wrote.
    pub fn save_pending(&self, model: &LearnedModel) -> bool {
        let mut landed = self.lock();
        let asked = self.asked.load(Ordering::Relaxed);
        if *landed >= asked {
            return false;
        }
        self.write(model);
        *landed = asked;
        true
    }

    /// A save's number, in the order asked.
    fn ask(&self) -> u64 {
        self.asked.fetch_add(1, Ordering::Relaxed) + 1
    }

    /// Writes save `number` unless a later one (or a set-aside) came first;
    /// whether it wrote.
    fn land(&self, number: u64, model: &LearnedModel) -> bool {
        let mut landed = self.lock();
        if *landed >= number {
            return false;
        }
        self.write(model);
        *landed = number;
        true
    }

    /// The daemon's planner: the config's kind over `library`'s nominal
    /// models, and the store it persists its estimate in. With the `learned`
    /// planner and a `learned_state_file`, the estimate starts from that file
    /// (the nominal prior if there is none yet); a file that does not fit the
    /// library is an error (it stops the start-up rather than being
    /// overwritten).
    pub fn planner_for(
        config: &Config,
        library: &crate::primitives::PrimitiveLibrary,
    ) -> anyhow::Result<(Box<dyn crate::planner::Planner>, Option<Self>)> {
        let nominal = library.nominal_models();
        let store = Self::for_config(config);
        let start = match &store {
            Some(s) => Some(s.load_or_prior(&nominal, &config.planner.learned)?),
            None => None,
        };
        let planner =
            crate::planner::build(config.planner.kind, &nominal, &config.planner, start, None)
                .map_err(|e| anyhow::anyhow!("planner: {e}"))?;
        Ok((planner, store))
    }

    /// The estimate in the file, or the nominal prior when there is none yet.
    pub fn load_or_prior(
        &self,
        nominal: &[NominalModel],
        priors: &LearnedPriors,
    ) -> anyhow::Result<LearnedModel> {
        let _writing = self.lock();
        let m = LearnedModel::load_or_prior(&self.path, nominal, priors).map_err(|e| {
            anyhow::anyhow!(
                "planner.learned_state_file: {e} (move the file away to start learning afresh)"
            )
        })?;
        let seen: u32 = (0..m.len()).map(|i| m.observations(i)).sum();
        info!(file = %self.path.display(), observations = seen, "learned estimate loaded");
        Ok(m)
    }

    /// Persists the estimate (atomically, creating the directory); a failure is
    /// logged, the estimate in memory goes on.
    /// Every save asked for before is then moot (the tests' synchronous save).
    #[cfg(test)]
    pub fn save(&self, model: &LearnedModel) {
        let mut landed = self.lock();
        self.write(model);
        *landed = self.asked.load(Ordering::Relaxed);
    }

    fn write(&self, model: &LearnedModel) {
        let path = &self.path;
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            if let Err(e) = std::fs::create_dir_all(dir) {
                warn!(dir = %dir.display(), "learned estimate not saved: {e}");
                return;
            }
        }
        match model.save(path) {
            Ok(()) => tracing::debug!(file = %path.display(), "learned estimate saved"),
            Err(e) => warn!("learned estimate not saved: {e}"),
        }
    }

    /// Moves the file of an estimate that no longer fits the library aside to
    /// `<file>.before-reload-<stamp>`; where it went, if there was a file.
    /// Saves still pending are dropped (they hold the old primitives' estimate).
    pub fn set_aside(&self) -> Option<PathBuf> {
        let mut landed = self.lock();
        *landed = self.asked.load(Ordering::Relaxed);
        if !self.path.exists() {
            return None;
        }
        let stamp = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        let mut aside = self.path.as_os_str().to_owned();
        aside.push(format!(".before-reload-{stamp}"));
        let aside = PathBuf::from(aside);
        match std::fs::rename(&self.path, &aside) {
            Ok(()) => {
                info!(kept = %aside.display(), "the learned estimate of the old primitives was set aside");
                Some(aside)
            }
            Err(e) => {
                warn!(file = %self.path.display(), "cannot set the old learned estimate aside: {e}");
                None
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!(
            "brittlestar-learned-store-{}-{name}",
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    #[test]
    fn saves_into_a_new_directory_loads_back_and_sets_aside() {
        let dir = scratch("roundtrip");
        let store = LearnedStore::at(dir.join("sub/learned.json"));
        let nominal = NominalModel::paper();
        let priors = LearnedPriors::default();
        let mut m = store.load_or_prior(&nominal, &priors).unwrap();
        assert_eq!(m.observations(0), 0, "no file yet: the prior");
        assert!(
            m.observe(0, &nominal[0].effect()),
            "a nominal step is accepted"
        );
        store.save(&m);
        let back = store.load_or_prior(&nominal, &priors).unwrap();
        assert_eq!(back.observations(0), 1);

        let aside = store.set_aside().expect("a file to set aside");
        assert!(!store.path.exists());
        assert!(aside.exists());
        assert!(aside
            .to_string_lossy()
            .contains("learned.json.before-reload-"));
        assert_eq!(store.set_aside(), None, "nothing left to set aside");
        let _ = std::fs::remove_dir_all(&dir);
    }

    fn observed(nominal: &[NominalModel], priors: &LearnedPriors, n: u32) -> LearnedModel {
        let mut m = LearnedModel::new(nominal, priors);
        for _ in 0..n {
            assert!(m.observe(0, &nominal[0].effect()));
        }
        m
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn background_saves_land_in_order_and_a_set_aside_drops_the_pending() {
        let dir = scratch("background");
        let store = LearnedStore::at(dir.join("learned.json"));
        let nominal = NominalModel::paper();
        let priors = LearnedPriors::default();
        for n in 1..=20 {
            store.save_in_background(observed(&nominal, &priors, n));
        }
        // The 20th lands; none of the older ones after it.
        let t0 = std::time::Instant::now();
        loop {
            let last = *store.lock();
            if last == 20 {
                break;
            }
            assert!(t0.elapsed().as_secs() < 30, "saves stuck at {last}");
            tokio::time::sleep(std::time::Duration::from_millis(5)).await;
        }
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
        let back = store.load_or_prior(&nominal, &priors).unwrap();
        assert_eq!(
            back.observations(0),
            20,
            "the newest estimate is the file's"
        );

        // Asked for in order, landing out of order: the older one is dropped.
        let (older, newer) = (store.ask(), store.ask());
        assert!(store.land(newer, &observed(&nominal, &priors, 3)));
        assert!(!store.land(older, &observed(&nominal, &priors, 2)));
        let back = store.load_or_prior(&nominal, &priors).unwrap();
        assert_eq!(back.observations(0), 3);
        // Asked for, then set aside before it ran: it must not land.
        let pending = store.ask();
        assert!(store.set_aside().is_some());
        assert!(!store.land(pending, &observed(&nominal, &priors, 4)));
        assert!(
            !store.path.exists(),
            "a save asked for before the set-aside wrote the old estimate back"
        );
        // The synchronous save supersedes what is pending.
        let _ = store.ask();
        store.save(&observed(&nominal, &priors, 5));
        assert!(
            !store.save_pending(&observed(&nominal, &priors, 6)),
            "none pending"
        );
        let _ = store.ask();
        assert!(store.save_pending(&observed(&nominal, &priors, 7)));
        assert!(!store.save_pending(&observed(&nominal, &priors, 8)));
        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
        let back = store.load_or_prior(&nominal, &priors).unwrap();
        assert_eq!(back.observations(0), 7);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_file_that_does_not_fit_the_library_stops_with_the_key_named() {
        let dir = scratch("misfit");
        let store = LearnedStore::at(dir.join("learned.json"));
        let priors = LearnedPriors::default();
        let m = store
            .load_or_prior(&NominalModel::paper(), &priors)
            .unwrap();
        store.save(&m);
        let three = vec![NominalModel::from_deg(0.05, 0.0); 3];
        let e = store.load_or_prior(&three, &priors).unwrap_err();
        let msg = e.to_string();
        assert!(msg.starts_with("planner.learned_state_file: "), "{msg}");
        assert!(msg.contains("move the file away"), "{msg}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn only_the_learned_planner_with_a_file_has_a_store() {
        let c = Config::parse(
            Path::new("/etc/b/x.toml"),
            "[planner]\nkind = \"learned\"\nlearned_state_file = \"state/l.json\"\n",
        )
        .unwrap();
        assert_eq!(
            LearnedStore::for_config(&c).map(|s| s.path),
            Some(PathBuf::from("/etc/b/state/l.json"))
        );
        let g = Config::parse(
            Path::new("/etc/b/x.toml"),
            "[planner]\nkind = \"greedy\"\nlearned_state_file = \"l.json\"\n",
        )
        .unwrap();
        assert_eq!(LearnedStore::for_config(&g), None);
    }
}
