//! SAC on candle against the inference side, and a short training run that must learn.

use bess_core::env::{ActionMode, EnvConfig, map_action};
use bess_core::metrics::DayMetrics;
use bess_core::optimum::{self, Optimum, ValueFunctions};
use bess_core::policy::{LearnedPolicy, PolicyError, PolicyManifest, PolicyNet, observation_names};
use bess_core::solver::{Controller, DecisionContext, SetPoint, Solver, run_day};
use bess_core::{Day, Distribution, NoiseModel, Scenario};
use bess_trainer::agent::{Agent, AgentConfig};
use bess_trainer::sac::{Sac, SacConfig};
use bess_trainer::training::{self, TrainRequest, Validation};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::path::Path;

mod common;

fn nsw() -> Day {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/2023-06-13/NSW.csv");
    Day::from_csv_str(&std::fs::read_to_string(&path).unwrap(), "NSW.csv").unwrap()
}

fn one_thread() {
    // SAFETY: tests in this file only read this variable; it is set before candle runs.
    unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
}

fn random_observations(n: usize, len: usize) -> Vec<Vec<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    (0..n)
        .map(|_| (0..len).map(|_| rng.random_range(-3.0..3.0)).collect())
        .collect()
}

#[test]
fn inference_forward_equals_candle_on_1000_observations() {
    one_thread();
    for env in [
        EnvConfig::default(),
        EnvConfig {
            action_mode: ActionMode::Paper,
            obs_mode: bess_core::ObsMode::Entropy,
            ..EnvConfig::default()
        },
    ] {
        let agent = Sac::new(
            SacConfig {
                seed: 5,
                ..SacConfig::default()
            },
            env.clone(),
        )
        .unwrap();
        let net = agent.policy_net().unwrap();
        let obs = random_observations(1000, env.obs_len());
        let candle = agent.deterministic_actions(&obs).unwrap();
        for (o, c) in obs.iter().zip(&candle) {
            let ours = net.act(o);
            assert_eq!(ours.len(), c.len());
            for (a, b) in ours.iter().zip(c) {
                assert!((a - f64::from(*b)).abs() <= 1e-5, "{a} vs {b}");
            }
        }
    }
}

#[test]
fn saved_policy_reloads_bit_exact() {
    one_thread();
    let env = EnvConfig::default();
    let a = Sac::new(
        SacConfig {
            seed: 1,
            ..SacConfig::default()
        },
        env.clone(),
    )
    .unwrap();
    let mut b = Sac::new(
        SacConfig {
            seed: 2,
            ..SacConfig::default()
        },
        env,
    )
    .unwrap();
    assert!(!a.weights_equal(&b).unwrap());
    b.load_safetensors(&a.to_safetensors(BTreeMap::new()).unwrap(), "a")
        .unwrap();
    assert!(a.weights_equal(&b).unwrap());
}

fn short_run(seed: u64, steps: u64) -> training::TrainedPolicy {
    run(seed, steps, steps / 3, false)
}

fn run(seed: u64, steps: u64, eval_every: u64, select: bool) -> training::TrainedPolicy {
    run_with(seed, steps, eval_every, select, SacConfig::default())
}

/// SAC's defaults with these imitation settings: `demo_weight`, `regret_weight`, `regret_replay`.
fn imitation(demo_weight: f64, regret_weight: f64, regret_replay: f64) -> SacConfig {
    SacConfig {
        demo_weight,
        regret_weight,
        regret_replay,
        ..SacConfig::default()
    }
}

fn run_with(
    seed: u64,
    steps: u64,
    eval_every: u64,
    select: bool,
    settings: SacConfig,
) -> training::TrainedPolicy {
    try_run_with(seed, steps, eval_every, select, settings).unwrap()
}

fn try_run_with(
    seed: u64,
    steps: u64,
    eval_every: u64,
    select: bool,
    settings: SacConfig,
) -> anyhow::Result<training::TrainedPolicy> {
    one_thread();
    let agent = AgentConfig::Sac(SacConfig {
        total_timesteps: steps,
        seed,
        ..settings
    });
    let request = common::nsw_request(EnvConfig::default(), agent, eval_every, 4, select);
    training::train(request, &mut |_, _| {})
}

#[test]
fn kept_checkpoint_is_the_best_validated_one() {
    // By 5,000 steps the policy meets the end target on the validation days, so several
    // checkpoints compete; the manifest must name the best of them and the agent must be it.
    let trained = run(1, 6000, 1000, true);
    let selectable: Vec<_> = trained
        .curve
        .iter()
        .filter(|p| p.eval_end_target_share >= training::SELECTABLE_END_TARGET_SHARE)
        .collect();
    assert!(
        selectable.len() >= 2,
        "too few checkpoints to choose from: {:?}",
        trained.curve
    );
    let best = selectable
        .iter()
        .min_by(|a, b| a.eval_gap_pct.total_cmp(&b.eval_gap_pct))
        .unwrap();
    let evaluation = &trained.manifest.evaluation;
    assert_eq!(evaluation.step, best.step);
    assert_eq!(evaluation.mean_gap_pct, best.eval_gap_pct);
    // The weights handed back are that checkpoint's: re-scoring them gives its figures exactly.
    let noise = NoiseModel::new(Distribution::Uniform, 0.1).unwrap();
    let validation = Validation::new(&[nsw()], &noise, 4, false, &EnvConfig::default()).unwrap();
    let (cost, gap, share) = validation.evaluate(&*trained.agent).unwrap();
    assert_eq!(
        (cost, gap, share),
        (
            best.eval_cost,
            best.eval_gap_pct,
            best.eval_end_target_share
        )
    );
}

#[test]
fn same_seed_gives_bit_identical_weights() {
    let a = short_run(3, 900);
    let b = short_run(3, 900);
    let c = short_run(4, 900);
    assert!(a.agent.weights_equal(&*b.agent).unwrap());
    assert!(!a.agent.weights_equal(&*c.agent).unwrap());
    // And the same file bytes, metadata included: the crate collects it in a `HashMap`, whose
    // order differs from map to map, so with eight keys an unsorted header would differ.
    let metadata: BTreeMap<String, String> =
        (0..8).map(|k| (format!("key{k}"), k.to_string())).collect();
    let file_a = a.agent.to_safetensors(metadata.clone()).unwrap();
    let file_b = b.agent.to_safetensors(metadata).unwrap();
    assert_eq!(file_a, file_b);
    let mut reloaded = c.agent;
    reloaded.load_safetensors(&file_a, "a").unwrap();
    assert!(reloaded.weights_equal(&*a.agent).unwrap());
}

#[test]
fn imitation_pulls_the_actor_toward_the_forecast_days_optimum() {
    // With `demo_weight` the actor's loss carries the squared distance of its deterministic
    // action from the DP's at the same state. Measured along the optimal path of the
    // noise-free day, the actor trained with it must sit far closer to the optimum's actions
    // than the same seed without it, after the same short run.
    let (env, day) = (EnvConfig::default(), nsw());
    let distance = |trained: &training::TrainedPolicy| {
        common::distance_from_optimum(&trained.agent.policy_net().unwrap(), &env, &day)
    };
    let plain = distance(&run_with(2, 1500, 1500, false, imitation(0.0, 0.0, 0.0)));
    let guided = distance(&run_with(2, 1500, 1500, false, imitation(5.0, 0.0, 0.0)));
    assert!(
        guided < 0.5 * plain && guided < 0.1,
        "mean squared distance from the optimum's actions: {guided} with imitation, {plain} without"
    );
}

#[test]
fn the_regret_term_makes_the_actors_mistakes_cheaper() {
    // With `regret_weight` (and no `demo_weight`) the actor's loss is what its deterministic
    // action costs against the DP's move, read off the stored table. Along the optimal path of
    // the noise-free day, what the actor's moves would cost must fall far below the same
    // seed's without it, after the same short run.
    let (env, day) = (EnvConfig::default(), nsw());
    let regret = |trained: &training::TrainedPolicy| {
        regret_along_optimum(&trained.agent.policy_net().unwrap(), &env, &day)
    };
    let plain = regret(&run_with(2, 1500, 1500, false, imitation(0.0, 0.0, 0.0)));
    let guided = regret(&run_with(2, 1500, 1500, false, imitation(0.0, 5.0, 0.0)));
    assert!(
        guided < 0.5 * plain,
        "mean regret of the actor's moves, $: {guided} with the regret term, {plain} without"
    );
    // Half of each batch drawn by the regret at the row's state (`regret_replay`) changes
    // which rows the actor learns from, not what it learns: most of the gain must stay (in
    // this short run it keeps three quarters of it: 2.7 $ against 1.9 without, 5.4 plain).
    let replayed = regret(&run_with(2, 1500, 1500, false, imitation(0.0, 5.0, 0.5)));
    assert!(
        replayed < 0.6 * plain,
        "mean regret of the actor's moves, $: {replayed} with the regret term and regret replay, {plain} without"
    );
}

/// What the actor's moves cost against the optimum's, $ a decision: the mean over the
/// noise-free day's optimal path of `Q*_t(e, b) - V*_t(e)` at the battery power `b` its action
/// maps to (no guard, as `EnvConfig::default()` has none).
fn regret_along_optimum(net: &PolicyNet, env: &EnvConfig, day: &Day) -> f64 {
    let values = ValueFunctions::new(&env.system, day).unwrap();
    let path = optimum::solve(&env.system, day).unwrap().energy_kwh;
    let scenario = Scenario::from_realised(day.clone());
    let p = env.system.battery_power_kw;
    let mut total = 0.0;
    for (t, &energy) in path[..day.len()].iter().enumerate() {
        let soc = energy / env.system.capacity_kwh;
        let obs = bess_core::observation::observe(env, &scenario, t, soc);
        let action = net.act(obs.as_slice());
        let (_, battery_kw) = bess_core::action::map_action(
            env.action_mode,
            &env.system,
            day.required_kw(t),
            &action,
            env.action_headroom,
            (-p, p),
        );
        total += values.cost_to_go(t, energy, battery_kw) - values.best_step(t, energy).cost;
    }
    total / day.len() as f64
}

/// Uniformly random battery actions, the reference a learner must clearly beat.
struct RandomPolicy(ChaCha8Rng);

impl Controller for RandomPolicy {
    // Not a solver of the comparison: scored as a user's schedule would be.
    fn solver(&self) -> Solver {
        Solver::User
    }
    fn act(&mut self, ctx: &DecisionContext<'_>) -> SetPoint {
        let a = self.0.random_range(-1.0..=1.0);
        let (grid_kw, battery_kw) = map_action(
            ActionMode::Battery,
            ctx.system,
            ctx.scenario.realised.required_kw(ctx.t),
            &[a],
            1.0,
            (-ctx.system.battery_power_kw, ctx.system.battery_power_kw),
        );
        SetPoint::GridAndBattery {
            grid_kw,
            battery_kw,
        }
    }
}

#[test]
fn a_short_training_run_learns() {
    // 6,000 steps: the critic loss first rises while the end-of-day term propagates back
    // through the day, then falls (see any curve in policies/*.curve.csv).
    assert_learned(&short_run(1, 6000));
}

#[test]
fn the_hand_written_update_learns_and_reproduces() {
    let hand = SacConfig {
        hand_written_update: true,
        ..SacConfig::default()
    };
    let trained = run_with(1, 6000, 2000, false, hand.clone());
    assert_learned(&trained);
    let settings = trained.manifest.training.sac.as_ref().unwrap();
    assert!(
        settings.hand_written_update,
        "the manifest names the update"
    );
    let again = run_with(1, 6000, 2000, false, hand);
    assert!(trained.agent.weights_equal(again.agent.as_ref()).unwrap());
    // Not the autograd update's weights (equal to rounding, not to the bit).
    let autograd = short_run(1, 600);
    let first = run_with(
        1,
        600,
        200,
        false,
        SacConfig {
            hand_written_update: true,
            ..SacConfig::default()
        },
    );
    assert!(!autograd.agent.weights_equal(first.agent.as_ref()).unwrap());
}

/// Clearly cheaper than random actions on ten noisy days, and the critic loss fell.
fn assert_learned(trained: &training::TrainedPolicy) {
    let env = EnvConfig::default();
    let noise = NoiseModel::new(Distribution::Uniform, 0.1).unwrap();
    let mut policy = LearnedPolicy::new(
        trained.agent.policy_net().unwrap(),
        env.clone(),
        trained.agent.algorithm(),
    );
    let mut random = RandomPolicy(ChaCha8Rng::seed_from_u64(7));
    let (mut learned, mut baseline) = (0.0, 0.0);
    for seed in 1_000_000..1_000_010 {
        let s = Scenario::sample(&nsw(), &noise, seed);
        let best = run_day(&mut Optimum::default(), &s, &env.system)
            .unwrap()
            .total_cost();
        learned += DayMetrics::from_trace(
            &run_day(&mut policy, &s, &env.system).unwrap(),
            &s,
            &env.system,
            best,
            0.0,
        )
        .adjusted_cost;
        baseline += DayMetrics::from_trace(
            &run_day(&mut random, &s, &env.system).unwrap(),
            &s,
            &env.system,
            best,
            0.0,
        )
        .adjusted_cost;
    }
    // "Clearly below": at least 3 % cheaper than random actions on the same ten days.
    assert!(
        learned < 0.97 * baseline,
        "learned {learned} vs random {baseline}"
    );
    let curve = &trained.curve;
    let (first, last) = (
        curve.first().unwrap().qf_loss,
        curve.last().unwrap().qf_loss,
    );
    assert!(last < first, "critic loss must fall: {first} -> {last}");
}

#[test]
fn wrong_shape_or_version_is_a_clear_error() {
    one_thread();
    let trained = short_run(1, 600);
    let manifest = serde_json::to_string(&trained.manifest).unwrap();
    let weights = trained.agent.to_safetensors(BTreeMap::new()).unwrap();
    LearnedPolicy::load(&manifest, &weights, "ok").unwrap();

    // A manifest that promises the entropy observation (11 inputs) for weights made for 8.
    let mut m: PolicyManifest = trained.manifest.clone();
    m.env.obs_mode = bess_core::ObsMode::Entropy;
    m.network.obs_len = 11;
    m.observation = observation_names(&m.env);
    let err = LearnedPolicy::load(&serde_json::to_string(&m).unwrap(), &weights, "p")
        .err()
        .unwrap();
    assert!(matches!(err, PolicyError::Shape { .. }), "{err}");
    assert!(err.to_string().contains("actor.fc1.weight"), "{err}");

    let mut m = trained.manifest.clone();
    m.format_version = 99;
    let err = LearnedPolicy::load(&serde_json::to_string(&m).unwrap(), &weights, "p")
        .err()
        .unwrap();
    assert!(matches!(err, PolicyError::Version { .. }), "{err}");

    // A manifest whose action mapping is out of range: the file and the field are named.
    let mut m = trained.manifest.clone();
    m.env.action_headroom = 3.0;
    let err = LearnedPolicy::load(&serde_json::to_string(&m).unwrap(), &weights, "p")
        .err()
        .unwrap();
    assert!(matches!(err, PolicyError::Manifest { .. }), "{err}");
    let text = err.to_string();
    assert!(
        text.starts_with("p.json") && text.contains("action_headroom"),
        "{err}"
    );

    // An unknown guard is refused by name; a manifest from before the guard existed (no
    // `soc_guard` field) loads with it off, as it was trained.
    let mut value = serde_json::to_value(&trained.manifest).unwrap();
    value["env"]["soc_guard"] = "sometimes".into();
    let err = LearnedPolicy::load(&value.to_string(), &weights, "p")
        .err()
        .unwrap();
    let text = err.to_string();
    assert!(
        text.starts_with("p.json")
            && text.contains("sometimes")
            && text.contains("window-and-target"),
        "{err}"
    );
    value["env"].as_object_mut().unwrap().remove("soc_guard");
    let (old, _) = LearnedPolicy::load(&value.to_string(), &weights, "old").unwrap();
    assert_eq!(old.env.soc_guard, bess_core::env::SocGuard::Off);

    // The time-left feature is a ninth input: a manifest that claims it for these 8-input
    // weights is refused, and so is one whose written-out layout is not its env's. One from
    // before the feature existed loads with it off.
    let mut m = trained.manifest.clone();
    m.env.time_left = true;
    m.observation = observation_names(&m.env);
    let err = LearnedPolicy::load(&serde_json::to_string(&m).unwrap(), &weights, "p")
        .err()
        .unwrap();
    assert!(matches!(err, PolicyError::Mismatch { .. }), "{err}");
    assert!(err.to_string().contains("time left"), "{err}");
    let mut m = trained.manifest.clone();
    m.observation.swap(6, 7);
    let err = LearnedPolicy::load(&serde_json::to_string(&m).unwrap(), &weights, "p")
        .err()
        .unwrap();
    assert!(err.to_string().contains("not the layout"), "{err}");
    value["env"].as_object_mut().unwrap().remove("time_left");
    let (old, _) = LearnedPolicy::load(&value.to_string(), &weights, "old").unwrap();
    assert!(!old.env.time_left);

    let err =
        PolicyNet::from_safetensors(b"not a file", &trained.manifest.network, "junk.safetensors")
            .unwrap_err();
    assert!(err.to_string().starts_with("junk.safetensors"), "{err}");
    assert!(
        PolicyManifest::from_json("{}", "empty.json")
            .unwrap_err()
            .to_string()
            .starts_with("empty.json")
    );
}

#[test]
fn flop_count_matches_the_hand_count() {
    // 8 inputs, 2 × 64, one action, batch 256; each product 2 · 256 · in · out:
    // actor forward 512 · (8·64 + 64·64 + 64·2) = 2,424,832, a critic's 512 · (9·64 + 64·64 +
    // 64) = 2,424,832; without their first layers 2,162,688 and 2,129,920.
    // Target 3 · 2,424,832; critics 2 · (2 · 2,424,832 + 2,129,920); actor 2 · 2,424,832 +
    // 2,162,688 + 4 · 2,424,832.
    let expected = 7_274_496.0 + 13_959_168.0 + 16_711_680.0;
    assert_eq!(
        bess_trainer::sac::flop_per_update(8, &[64, 64], 1, 256),
        expected
    );
    // The hand-written update's actor loss takes each critic's input gradient at the action's
    // column only: 2 · (2 · 256 · 64 · 1) where autograd does 2 · (2 · 256 · 64 · 9).
    assert_eq!(
        bess_trainer::sac_hand::flop_per_update(8, &[64, 64], 1, 256),
        expected - 2.0 * 2.0 * 256.0 * 64.0 * 8.0
    );
}

#[test]
fn the_update_products_are_every_layer_s_products() {
    use bess_trainer::sac::{ProductKind, update_products};
    let count = |products: &[bess_trainer::sac::Product], kind| {
        products.iter().filter(|p| p.kind == kind).count()
    };
    for (obs, hidden) in [(8, [64, 64]), (70, [128, 128])] {
        let products = update_products(obs, &hidden, 1, 256);
        // Layers: the actor 4 (two hidden, two heads), a critic 3. Forward: the target's actor
        // and two critics, the critics' loss's two, the actor's loss's actor and two critics.
        assert_eq!(count(&products, ProductKind::Forward), 2 * 4 + 6 * 3);
        // Inputs: the critics' loss 2 · 2, the actor 3 (not its first), the frozen critics 2 · 3.
        assert_eq!(count(&products, ProductKind::InputGradient), 4 + 3 + 6);
        // Weights and biases: the critics' loss 2 · 3, the actor 4.
        assert_eq!(count(&products, ProductKind::WeightGradient), 10);
        assert_eq!(count(&products, ProductKind::BiasGradient), 10);
        let weight_gradient = products
            .iter()
            .find(|p| p.kind == ProductKind::WeightGradient)
            .unwrap();
        // `gᵀ · x` of the first critic's first layer: (64 × 256) · (256 × (obs + 1)).
        assert_eq!(
            (
                weight_gradient.rows,
                weight_gradient.inner,
                weight_gradient.cols
            ),
            (hidden[0], 256, obs + 1)
        );
    }
}

#[test]
fn validation_days_carry_the_tariff_families_in_turn() {
    use bess_core::tariffs::TariffFamily;
    let noise = NoiseModel::new(Distribution::None, 0.1).unwrap();
    let day = nsw();
    let env = EnvConfig::default();
    let plain = Validation::new(std::slice::from_ref(&day), &noise, 14, false, &env).unwrap();
    let mixed = Validation::new(std::slice::from_ref(&day), &noise, 14, true, &env).unwrap();
    for (k, (p, m)) in plain.scenarios.iter().zip(&mixed.scenarios).enumerate() {
        assert_eq!(
            p.nominal.tariff, day.tariff,
            "day {k} without families keeps its tariff"
        );
        let family = TariffFamily::ALL[k % 7];
        if family == TariffFamily::Real {
            assert_eq!(m.nominal.tariff, day.tariff, "day {k}");
        } else {
            assert_ne!(
                m.nominal.tariff,
                day.tariff,
                "day {k}: {} laid over",
                family.name()
            );
        }
        if family == TariffFamily::Flat {
            let first = m.nominal.tariff[0];
            assert!(
                m.nominal.tariff.iter().all(|&p| p == first),
                "day {k} is flat"
            );
        }
        // Everything but the tariff is the day's own.
        assert_eq!(m.nominal.pv_kw, day.pv_kw);
        assert_eq!(m.nominal.demand_kw, day.demand_kw);
    }
    // The same family on days 1 and 8, drawn with each day's seed: two different flat levels.
    assert_ne!(
        mixed.scenarios[1].nominal.tariff,
        mixed.scenarios[8].nominal.tariff
    );
}

#[test]
fn the_family_pooled_gap_weighs_each_family_the_same() {
    use bess_trainer::training::family_pooled_gap_pct;
    // Days 0 and 2 are family 0, days 1 and 3 family 1.
    let adjusted = [110.0, 1_050.0, 220.0, 1_050.0];
    let optimum = [100.0, 1_000.0, 200.0, 1_000.0];
    // Family 0: 330 / 300 → 10 %; family 1: 2,100 / 2,000 → 5 %; mean 7.5 %.
    assert!((family_pooled_gap_pct(&adjusted, &optimum, 2) - 7.5).abs() < 1e-12);
    // Pooled over every day: 2,430 / 2,300 → 5.652… %, the costly family's figure nearly.
    let pooled = 100.0 * 130.0 / 2_300.0;
    assert!((family_pooled_gap_pct(&adjusted, &optimum, 1) - pooled).abs() < 1e-12);
    // A negative optimum (a day the battery earns on) divides by its size.
    assert!((family_pooled_gap_pct(&[-90.0], &[-100.0], 1) - 10.0).abs() < 1e-12);
}

#[test]
fn the_regret_table_is_read_by_linear_interpolation() {
    // At a grid action the table's own entry; between two, the straight line; and the slope
    // candle differentiates is that line's, the money a unit of action costs there (checked
    // between grid actions: at one, the slope is a kink's).
    use bess_trainer::nn::{REGRET_ACTIONS, interpolate_regret, regret_action};
    use candle_core::{Device, Tensor, Var};
    let table: Vec<f32> = (0..REGRET_ACTIONS)
        .map(|k| (k as f32 - 10.0).abs())
        .collect();
    let rows = 3;
    let regrets =
        Tensor::from_vec(table.repeat(rows), (rows, REGRET_ACTIONS), &Device::Cpu).unwrap();
    let half = (regret_action(1) - regret_action(0)) / 2.0;
    let at = [
        regret_action(4) + half / 2.0,
        regret_action(12) + half,
        regret_action(10),
    ];
    let action = Var::from_vec(at.map(|a| a as f32).to_vec(), (rows, 1), &Device::Cpu).unwrap();
    let read = interpolate_regret(action.as_tensor(), &regrets).unwrap();
    let values: Vec<f32> = read.flatten_all().unwrap().to_vec1().unwrap();
    for (got, expected) in values.iter().zip([5.75, 2.5, 0.0]) {
        assert!((got - expected).abs() < 1e-5, "{values:?}");
    }
    let grads = read.sum_all().unwrap().backward().unwrap();
    let slope: Vec<f32> = grads
        .get(action.as_tensor())
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    let per_unit = (1.0 / (2.0 * half)) as f32;
    assert!((slope[0] + per_unit).abs() < 1e-3, "{slope:?}");
    assert!((slope[1] - per_unit).abs() < 1e-3, "{slope:?}");
}

#[test]
fn the_nearest_optimal_target_takes_the_actors_side_of_a_ridge() {
    // Row 0: two optimal moves (full discharge and full charge), idle the worst: the target is
    // the end the actor is nearer, whichever the DP chose. Row 1: one optimum at +0.5 (the
    // DP's action, off the grid's best by a hair): the target stays by it, whatever the actor
    // does. Row 2: every move the same: nothing to imitate, the target is the actor's action
    // (to the grid's spacing).
    use bess_trainer::nn::{REGRET_ACTIONS, nearest_optimal_targets, regret_action};
    use candle_core::{Device, Tensor};
    let ridge: Vec<f32> = (0..REGRET_ACTIONS)
        .map(|k| 1.0 - regret_action(k).abs() as f32)
        .collect();
    let single: Vec<f32> = (0..REGRET_ACTIONS)
        .map(|k| (regret_action(k) as f32 - 0.5).abs())
        .collect();
    let flat = vec![0.0; REGRET_ACTIONS];
    let table = [ridge, single, flat].concat();
    let regrets = Tensor::from_vec(table, (3, REGRET_ACTIONS), &Device::Cpu).unwrap();
    let targets = |actions: [f32; 3], demos: [f32; 3]| -> Vec<f32> {
        let action = Tensor::from_vec(actions.to_vec(), (3, 1), &Device::Cpu).unwrap();
        let demo = Tensor::from_vec(demos.to_vec(), (3, 1), &Device::Cpu).unwrap();
        let t = nearest_optimal_targets(&action, &demo, &regrets, 0.02).unwrap();
        t.flatten_all().unwrap().to_vec1().unwrap()
    };
    assert_eq!(
        targets([0.1, -0.8, 0.33], [-1.0, 0.5, 0.0]),
        [1.0, 0.5, 0.35]
    );
    assert_eq!(
        targets([-0.1, 0.9, -0.61], [1.0, 0.49, 0.0]),
        [-1.0, 0.5, -0.6]
    );
    // Share 0 keeps only the least regrets (and the DP's own action).
    let action = Tensor::from_vec(vec![0.9f32, 0.9, 0.9], (3, 1), &Device::Cpu).unwrap();
    let demo = Tensor::from_vec(vec![-1.0f32, 0.49, 0.0], (3, 1), &Device::Cpu).unwrap();
    let t = nearest_optimal_targets(&action, &demo, &regrets, 0.0).unwrap();
    assert_eq!(
        t.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
        [1.0, 0.5, 0.9]
    );
}

#[test]
fn regret_replay_is_refused_without_its_regret_or_outside_a_share() {
    let env = EnvConfig::default();
    let err = bess_trainer::sac::Sac::new(imitation(1.0, 0.0, 0.5), env.clone())
        .err()
        .expect("regret_replay without regret_weight");
    assert!(err.to_string().contains("regret_weight"), "{err}");
    let err = bess_trainer::sac::Sac::new(imitation(0.0, 5.0, 1.5), env)
        .err()
        .expect("regret_replay above 1");
    assert!(err.to_string().contains("regret_replay = 1.5"), "{err}");
}

#[test]
fn day_replay_outside_a_share_is_refused_by_name() {
    let config = SacConfig {
        day_replay: -0.25,
        ..SacConfig::default()
    };
    let err = bess_trainer::sac::Sac::new(config, EnvConfig::default())
        .err()
        .expect("day_replay below 0");
    assert!(err.to_string().contains("day_replay = -0.25"), "{err}");
}

/// A short run on a pool of NSW's day under drawn tariffs, as the calendar trains.
fn pool_run(seed: u64, day_replay: f64) -> anyhow::Result<training::TrainedPolicy> {
    one_thread();
    let noise = NoiseModel::new(Distribution::Uniform, 0.1).unwrap();
    let pool = bess_core::env::DayPool {
        days: vec![nsw()],
        noises: vec![noise],
        variety: bess_core::tariffs::TariffVariety::with_real_share(0.2),
    };
    let request = TrainRequest {
        region: "NSW",
        distribution: "uniform".into(),
        envelope: 0.1,
        days: training::TrainingDays::Calendar {
            pool,
            description: "test pool".into(),
        },
        validation_nominals: vec![nsw()],
        validation_noise: noise,
        env: EnvConfig::default(),
        agent: AgentConfig::Sac(SacConfig {
            total_timesteps: 1_500,
            seed,
            day_replay,
            ..imitation(1.0, 5.0, 0.0)
        }),
        eval_every: 1_500,
        validation_days: 2,
        validation_tariff_families: false,
        select_best_checkpoint: false,
        select_on_pooled_gap: false,
        command: "test".into(),
        init: None,
    };
    training::train(request, &mut |_, _| {})
}

#[test]
fn day_replay_is_reproducible_changes_the_run_and_needs_a_pool() {
    let a = pool_run(5, 0.5).unwrap();
    let b = pool_run(5, 0.5).unwrap();
    let off = pool_run(5, 0.0).unwrap();
    assert!(
        a.agent.weights_equal(&*b.agent).unwrap(),
        "same seed, same replays"
    );
    assert!(
        !a.agent.weights_equal(&*off.agent).unwrap(),
        "replayed days are other experience"
    );
    assert_eq!(a.manifest.training.sac.as_ref().unwrap().day_replay, 0.5);
    // On the paper's one day there is nothing to replay: refused, not ignored.
    let settings = SacConfig {
        day_replay: 0.5,
        ..imitation(1.0, 0.0, 0.0)
    };
    let err = try_run_with(5, 600, 600, false, settings)
        .err()
        .expect("a profile day has no pool to replay from");
    assert!(err.to_string().contains("--calendar"), "{err}");
}
