//! The long work inside one call gives up once the installed interrupt probe says stop:
//! recording τ_E, initialising the networks, the BC warm start (`worker::interrupt`).

use std::sync::Arc;

use coalition_worker::interrupt::{self, Probe};
use coalition_worker::rl::{Algorithm, ExperimentConfig, NullSink, Trainer};
use coalition_worker::threads::Threads;

fn quick() -> ExperimentConfig {
    ExperimentConfig::from_toml_str(include_str!("../../../specs/quick.toml")).unwrap()
}

fn stop() -> Option<Probe> {
    Some(Arc::new(|| true))
}

#[test]
fn building_a_trainer_gives_up_when_interrupted() {
    // IADRL records τ_E first; PPO has none, so its first long step is the networks' init.
    for alg in [Algorithm::Iadrl, Algorithm::Ppo] {
        let mut cfg = ExperimentConfig {
            algorithm: alg,
            ..quick()
        };
        if alg == Algorithm::Ppo {
            // PPO has no demonstrations, so none of the BC terms.
            cfg.bc.pretrain_updates = 0;
            cfg.bc.regularization = 0.0;
            cfg.bc.dagger_rows = 0;
        }
        let err = interrupt::scoped(stop(), || {
            Trainer::new(cfg.clone(), None, &Threads::new(2).unwrap())
        })
        .unwrap_err();
        assert!(err.to_string().contains("interrupted"), "{alg:?}: {err}");
        // Without a probe the same build succeeds.
        Trainer::new(cfg, None, &Threads::single()).unwrap();
    }
}

#[test]
fn the_bc_warm_start_gives_up_when_interrupted_even_on_a_pool_thread() {
    let cfg = quick();
    assert!(cfg.bc.pretrain_updates > 0);
    let mut t = Trainer::new(cfg, None, &Threads::new(2).unwrap()).unwrap();
    let err = interrupt::scoped(stop(), || t.run_iteration(&mut NullSink)).unwrap_err();
    assert!(err.to_string().contains("interrupted"), "{err}");
    assert_eq!(t.iteration(), 0);
}
