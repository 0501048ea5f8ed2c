//! The student's distillation term, its pure-imitation arm and their config: the loss by hand,
//! its gradient, a weight of 0 that leaves the update as without it, and a tiny student that
//! the term brings to its teacher where the variant PPO alone does not.

use burn::tensor::{Device, Tensor, TensorData};
use learner::RunState;
use learner::loss::{DistillInputs, LossCoefficients, LossInputs, distill_loss, ppo_loss};
use learner::update::ppo_update;
use nets::config::{DistillLoss, StudentAlgorithm};
use nets::{MlpActorCritic, TrainConfig};
use rand::SeedableRng;
use sim::{ACTION_LEN, TomlConfig};

use crate::learning::{fingerprint, flat_batch, student_entropies, tiny_config, tiny_student_config, trained_teacher};

fn t2(rows: &[[f32; ACTION_LEN]]) -> Tensor<2> {
    let flat: Vec<f32> = rows.iter().flatten().copied().collect();
    Tensor::from_data(TensorData::new(flat, [rows.len(), ACTION_LEN]), &Device::flex())
}

fn t1(values: &[f32]) -> Tensor<1> {
    Tensor::from_data(TensorData::new(values.to_vec(), [values.len()]), &Device::flex())
}

fn scalar(t: Tensor<1>) -> f64 {
    t.into_scalar::<f32>() as f64
}

/// Two samples; the second teacher mean (1.5) lies past the action box and counts as 1.
fn two_samples(kind: DistillLoss, means: Tensor<2>, log_std: Tensor<1>) -> DistillInputs {
    DistillInputs {
        kind,
        weight: 1.0,
        means,
        log_std,
        teacher_means: t2(&[[0.5, 0.0, 0.0, 0.0], [1.5, 0.0, 0.0, -0.2]]),
        teacher_log_std: t2(&[[-1.5; ACTION_LEN], [-1.5; ACTION_LEN]]),
    }
}

#[test]
fn the_distillation_losses_by_hand() {
    let means = || t2(&[[0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]]);
    // MSE: per sample Σ (μ - clip(μ_ξ))² + Σ (log σ - log σ_ξ)², log σ = -1 against -1.5.
    let log_std = || t1(&[-1.0; ACTION_LEN]);
    let mse = scalar(distill_loss(two_samples(DistillLoss::Mse, means(), log_std())));
    let want = (0.25 + (1.0 + 0.04)) / 2.0 + ACTION_LEN as f64 * 0.25;
    assert!((mse - want).abs() < 1e-5, "mse {mse} != {want}");
    // KL(N(μ_ξ, σ_ξ²) ‖ N(μ, σ²)) per dimension: log σ/σ_ξ + (σ_ξ² + (μ_ξ - μ)²) / (2σ²) - 1/2.
    let kl = scalar(distill_loss(two_samples(DistillLoss::Kl, means(), log_std())));
    let (var, teacher_var) = ((-2.0f64).exp(), (-3.0f64).exp());
    let per_dim = |d: f64| 0.5 + (teacher_var + d * d) / (2.0 * var) - 0.5;
    let want = (per_dim(0.5) + 3.0 * per_dim(0.0) + per_dim(1.0) + 2.0 * per_dim(0.0) + per_dim(0.2)) / 2.0;
    assert!((kl - want).abs() < 1e-4, "kl {kl} != {want}");
    // Equal distributions are at distance 0 by either measure.
    for kind in [DistillLoss::Mse, DistillLoss::Kl] {
        let same = DistillInputs {
            kind,
            weight: 1.0,
            means: t2(&[[0.3, -0.2, 0.1, 0.9]]),
            log_std: t1(&[-1.2; ACTION_LEN]),
            teacher_means: t2(&[[0.3, -0.2, 0.1, 0.9]]),
            teacher_log_std: t2(&[[-1.2; ACTION_LEN]]),
        };
        assert!(scalar(distill_loss(same)).abs() < 1e-6, "{kind:?}");
    }
}

#[test]
fn the_mse_term_pulls_each_mean_toward_the_clipped_teacher_mean() {
    let device = Device::flex().autodiff();
    let means =
        Tensor::<2>::from_data(TensorData::new(vec![0.0f32; 2 * ACTION_LEN], [2, ACTION_LEN]), &device).require_grad();
    let log_std =
        Tensor::<1>::from_data(TensorData::new(vec![-1.0f32; ACTION_LEN], [ACTION_LEN]), &device).require_grad();
    let inputs = DistillInputs {
        kind: DistillLoss::Mse,
        weight: 1.0,
        means: means.clone(),
        log_std: log_std.clone(),
        teacher_means: Tensor::from_data(
            TensorData::new(vec![0.5f32, 0.0, 0.0, 0.0, 1.5, 0.0, 0.0, -0.2], [2, ACTION_LEN]),
            &device,
        ),
        teacher_log_std: Tensor::from_data(TensorData::new(vec![-1.5f32; 2 * ACTION_LEN], [2, ACTION_LEN]), &device),
    };
    let grads = distill_loss(inputs).backward();
    let g_means: Vec<f32> = means.grad(&grads).unwrap().into_data().try_to_vec::<f32>().unwrap();
    // d/dμ of mean_b Σ (μ - clip(μ_ξ))² = 2 (μ - clip(μ_ξ)) / B, B = 2.
    let want = [-0.5, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.2];
    for (g, w) in g_means.iter().zip(want) {
        assert!((g - w).abs() < 1e-6, "means' gradient {g_means:?}, want {want:?}");
    }
    // d/d log σ of mean_b Σ (log σ - log σ_ξ)² = 2 (log σ - log σ_ξ) = 1 per dimension.
    let g_log_std: Vec<f32> = log_std.grad(&grads).unwrap().into_data().try_to_vec::<f32>().unwrap();
    assert!(g_log_std.iter().all(|g| (g - 1.0).abs() < 1e-6), "log std's gradient {g_log_std:?}");
}

#[test]
fn the_weighted_term_adds_to_the_ppo_loss_and_imitation_drops_the_policy_gradient() {
    let coefficients = crate::learning::coefficients(false);
    let inputs = |distill: Option<DistillInputs>| LossInputs { distill, ..crate::learning::inputs(None) };
    let term = |weight: f64| {
        let mut d = two_samples(DistillLoss::Mse, t2(&[[0.0; ACTION_LEN]; 2]), t1(&[-1.0; ACTION_LEN]));
        d.weight = weight;
        d
    };
    let plain = ppo_loss(&coefficients, inputs(None));
    let with = ppo_loss(&coefficients, inputs(Some(term(0.5))));
    let distill = scalar(with.distill.clone());
    let (plain_total, with_total) = (scalar(plain.total.clone()), scalar(with.total));
    assert!(
        (with_total - (plain_total + 0.5 * distill)).abs() < 1e-5,
        "{with_total} != {plain_total} + 0.5 * {distill}"
    );
    assert_eq!(scalar(plain.distill), 0.0, "no term, nothing logged");
    let zero = ppo_loss(&coefficients, inputs(Some(term(0.0))));
    assert_eq!(scalar(zero.total).to_bits(), plain_total.to_bits(), "a weight of 0 adds nothing, bit for bit");
    // Pure imitation: the value loss and the distillation term, no surrogate, no entropy bonus.
    let imitation = ppo_loss(&LossCoefficients { policy_gradient: 0.0, ..coefficients }, inputs(Some(term(1.0))));
    let want = 0.5 * scalar(plain.value) + distill;
    assert!((scalar(imitation.total) - want).abs() < 1e-5);
}

/// A copy of `state` that trains independently of it.
fn copy(state: &RunState<MlpActorCritic>, config: &TrainConfig) -> RunState<MlpActorCritic> {
    RunState {
        model: state.model.clone(),
        optimizer: learner::update::adam(config),
        obs_rms: state.obs_rms.clone(),
        return_rms: state.return_rms.clone(),
        global_step: 0,
        updates_done: 0,
    }
}

#[test]
fn a_distillation_weight_of_0_leaves_the_update_bit_for_bit_and_a_weight_moves_it_toward_the_teacher() {
    let mut config = tiny_config();
    (config.student.distill_weight_start, config.student.distill_weight_end) = (0.0, 0.0);
    let device = Device::flex().autodiff();
    let state = RunState::<MlpActorCritic>::init(&config, &device).unwrap();
    let before = fingerprint(&state);
    let n = 64;
    let plain = flat_batch(n, 0.1);
    let mut with_teacher = flat_batch(n, 0.1);
    let teacher_mean = [0.8f32, -0.8, 0.8, -0.8];
    with_teacher.teacher_means = teacher_mean.repeat(n);
    with_teacher.teacher_log_std = vec![-1.5; n * ACTION_LEN];
    let update = |config: &TrainConfig, batch| {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
        let (state, outcome) = ppo_update(config, copy(&state, config), batch, None, 1e-3, &mut rng, &device);
        assert!(outcome.is_ok());
        fingerprint(&state)
    };
    // The teacher's actions in the batch, at weight 0: the parameters are those without them.
    let without = update(&config, &plain);
    assert_eq!(update(&config, &with_teacher), without, "weight 0 changes nothing, bit for bit");
    // A weight moves the means nearer the teacher's than they were and than the update without
    // the term leaves them.
    let mut distilling = config.clone();
    (distilling.student.distill_weight_start, distilling.student.distill_weight_end) = (5.0, 5.0);
    let pulled = update(&distilling, &with_teacher);
    let distance = |means: &[f32]| -> f32 {
        means.chunks(ACTION_LEN).flat_map(|m| m.iter().zip(teacher_mean).map(|(a, b)| (a - b).powi(2))).sum()
    };
    assert!(
        distance(&pulled) < distance(&without) && distance(&pulled) < distance(&before),
        "distance to the teacher: before {:.4}, plain update {:.4}, distilled {:.4}",
        distance(&before),
        distance(&without),
        distance(&pulled)
    );
}

#[test]
fn bad_student_fields_are_named() {
    let check = crate::assert_refused::<TrainConfig>;
    check("[student]\nalgorithm = \"distillation\"", "unknown variant `distillation`");
    check("[student]\ndistill_loss = \"l1\"", "unknown variant `l1`");
    check("[student]\ndistill_weight_start = -1.0", "student.distill_weight_start");
    check("[student]\ndistill_weight_end = nan", "student.distill_weight_end");
    check("[student]\nalgorithm = \"dagger\"\ndistill_weight_start = 0.0", "student.distill_weight_start");
    check("[student]\nalgorithm = \"dagger\"\ndistill_weight_end = 0.0", "student.distill_weight_end");
    check("[student]\nalgorithm = \"ppo\"\ndistill_weight_end = -1.0", "student.distill_weight_end");
    check("[student]\neps_start = 1.5", "student.eps_start");
    check("[student]\ndistil_weight_start = 1.0", "unknown field");
    let ok = "[student]\nalgorithm = \"dagger\"\ndistill_weight_start = 1.0\ndistill_weight_end = 0.5";
    let config = TrainConfig::from_toml_str(ok).unwrap();
    assert_eq!(config.student.algorithm, StudentAlgorithm::Dagger);
    assert!(config.student.distills());
    // The weight follows its schedule: the start at the first update, the end at the last.
    assert_eq!(config.distill_weight_at(0), 1.0);
    assert_eq!(config.distill_weight_at(config.num_updates() - 1), 0.5);
    // Plain PPO has no teacher to distil: it takes no teacher's actions whatever the weight.
    let ppo = TrainConfig::from_toml_str("[student]\nalgorithm = \"ppo\"\ndistill_weight_start = 1.0").unwrap();
    assert!(!ppo.student.distills());
}

/// How far below its tiny teacher a tiny student may evaluate and count as its equal.
const MARGIN: f64 = 1.0;

#[test]
fn on_the_tiny_task_distillation_brings_the_student_to_its_teacher_where_the_variant_ppo_alone_does_not() {
    let teacher = trained_teacher(true);
    let (teacher_config, teacher_state) =
        learner::checkpoint::load::<MlpActorCritic>(teacher, &Device::flex()).unwrap();
    let teacher_alone = actor::eval::evaluate_trained(
        &teacher_config,
        &teacher_state.model,
        &teacher_state.obs_rms,
        32,
        true,
        actor::eval::EVAL_SEED,
    )
    .unwrap()
    .mean_return;
    // The variant PPO with the lab's best settings (own values, mixture density, ε 0.5 -> 0),
    // with and without the distillation term, and the defaults (DAgger).
    let mut variant = tiny_student_config();
    variant.run.seed = 2;
    variant.student = nets::config::StudentConfig {
        algorithm: StudentAlgorithm::VariantPpo,
        distill_weight_start: 0.0,
        distill_weight_end: 0.0,
        ..nets::config::StudentConfig::default()
    };
    let mut distill = variant.clone();
    (distill.student.distill_weight_start, distill.student.distill_weight_end) = (1.0, 1.0);
    let mut dagger = variant.clone();
    dagger.student = nets::config::StudentConfig::default();
    assert_eq!(dagger.student.algorithm, StudentAlgorithm::Dagger);
    let (_, variant_alone) = student_entropies(&variant);
    let (_, distill_alone) = student_entropies(&distill);
    let (_, dagger_alone) = student_entropies(&dagger);
    eprintln!(
        "tiny teacher {teacher_alone:.2}, variant PPO {variant_alone:.2}, with distillation {distill_alone:.2}, DAgger {dagger_alone:.2}"
    );
    for (what, alone) in [("with distillation", distill_alone), ("DAgger", dagger_alone)] {
        assert!(alone > teacher_alone - MARGIN, "{what} {alone:.2}, teacher {teacher_alone:.2}");
    }
    assert!(variant_alone < teacher_alone - MARGIN, "variant PPO {variant_alone:.2}, teacher {teacher_alone:.2}");
}
