//! Golden tests: each value below is computed by hand (or by the Python line quoted) in the
//! comment next to it.

use candle_core::{Device, Tensor, Var};
use coalition_worker::rl::{bc, gail, gaussian, iadrl, nn::Mlp, ppo, rng::Rng};

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

fn t1(v: &[f32]) -> Tensor {
    Tensor::from_slice(v, v.len(), &Device::Cpu).unwrap()
}

#[test]
fn gae_without_episode_ends() {
    // γ = 0.9, λ = 0.8, one agent, r = [1, 2, 3], V = [0.5, 1.0, 1.5], V(o_T) = 2.0.
    // δ2 = 3 + 0.9·2.0 − 1.5 = 3.3      A2 = 3.3
    // δ1 = 2 + 0.9·1.5 − 1.0 = 2.35     A1 = 2.35 + 0.72·3.3   = 4.726
    // δ0 = 1 + 0.9·1.0 − 0.5 = 1.4      A0 = 1.4  + 0.72·4.726 = 4.80272
    // R = A + V = [5.30272, 5.726, 4.8]
    let (adv, ret) = ppo::gae(
        &[1.0, 2.0, 3.0],
        &[0.5, 1.0, 1.5],
        &[0.0; 3],
        &[2.0],
        &[false; 3],
        &[false; 3],
        1,
        0.9,
        0.8,
    );
    let want = [4.80272, 4.726, 3.3];
    for (a, w) in adv.iter().zip(want) {
        assert!(close(*a as f64, w, 1e-5), "{adv:?}");
    }
    let want_r = [5.30272, 5.726, 4.8];
    for (r, w) in ret.iter().zip(want_r) {
        assert!(close(*r as f64, w, 1e-5), "{ret:?}");
    }
}

#[test]
fn gae_termination_does_not_bootstrap_truncation_does() {
    // Same numbers, the episode ends at t = 1.
    // Terminated: δ1 = 2 − 1.0 = 1.0, A1 = 1.0 (no carry); A0 = 1.4 + 0.72·1.0 = 2.12; A2 = 3.3.
    let (adv, _) = ppo::gae(
        &[1.0, 2.0, 3.0],
        &[0.5, 1.0, 1.5],
        &[0.0, 4.0, 0.0],
        &[2.0],
        &[false, true, false],
        &[false; 3],
        1,
        0.9,
        0.8,
    );
    for (a, w) in adv.iter().zip([2.12, 1.0, 3.3]) {
        assert!(close(*a as f64, w, 1e-5), "terminated {adv:?}");
    }
    // Truncated with V(o_final) = 4.0: δ1 = 2 + 0.9·4.0 − 1.0 = 4.6, A1 = 4.6;
    // A0 = 1.4 + 0.72·4.6 = 4.712.
    let (adv, _) = ppo::gae(
        &[1.0, 2.0, 3.0],
        &[0.5, 1.0, 1.5],
        &[0.0, 4.0, 0.0],
        &[2.0],
        &[false; 3],
        &[false, true, false],
        1,
        0.9,
        0.8,
    );
    for (a, w) in adv.iter().zip([4.712, 4.6, 3.3]) {
        assert!(close(*a as f64, w, 1e-5), "truncated {adv:?}");
    }
}

#[test]
fn gae_keeps_agents_apart() {
    // Two agents interleaved [t][n]; agent 1 has zero rewards and values, so its advantages
    // are 0, and agent 0's match the single-agent case above.
    let (adv, _) = ppo::gae(
        &[1.0, 0.0, 2.0, 0.0, 3.0, 0.0],
        &[0.5, 0.0, 1.0, 0.0, 1.5, 0.0],
        &[0.0; 6],
        &[2.0, 0.0],
        &[false; 6],
        &[false; 6],
        2,
        0.9,
        0.8,
    );
    assert!(close(adv[0] as f64, 4.80272, 1e-5) && adv[1] == 0.0 && adv[5] == 0.0);
}

#[test]
fn clipped_policy_loss_eq_8_9() -> candle_core::Result<()> {
    // ratio ρ = [1, 1.5, 0.5], A = [1, 2, −1], ε = 0.2.
    // s0: max(−1·1, −1·1)       = −1
    // s1: max(−2·1.5, −2·1.2)   = −2.4   (clipped: no gain beyond 1 + ε)
    // s2: max(1·0.5, 1·0.8)     =  0.8   (clipped: a negative advantage cannot push below 1 − ε)
    // loss = (−1 − 2.4 + 0.8)/3 = −0.8666667; clip fraction 2/3;
    // approx_kl = mean((ρ−1) − ln ρ) = 0.0958940 (python: sum((x-1)-log(x) for x in r)/3).
    let new = t1(&[0.0, 1.5f32.ln(), 0.5f32.ln()]);
    let old = t1(&[0.0, 0.0, 0.0]);
    let adv = t1(&[1.0, 2.0, -1.0]);
    let pl = ppo::clipped_policy_loss(&new, &old, &adv, 0.2)?;
    assert!(close(pl.loss.to_scalar::<f32>()? as f64, -0.8666667, 1e-6));
    assert!(close(pl.clip_frac, 2.0 / 3.0, 1e-9));
    assert!(close(pl.approx_kl, 0.0958940, 1e-6), "{}", pl.approx_kl);
    Ok(())
}

#[test]
fn value_clipping() -> candle_core::Result<()> {
    // V = [1.0, 2.0], V_old = [0.5, 2.0], R = [2.0, 1.0], c = 0.2.
    // s0: unclipped (1 − 2)² = 1; clipped V = 0.5 + clip(0.5) = 0.7 → (0.7 − 2)² = 1.69; max 1.69
    // s1: unclipped (2 − 1)² = 1; clipped 2.0 → 1; max 1
    // loss = ½·(1.69 + 1)/2 = 0.6725; unclipped ½·(1 + 1)/2 = 0.5.
    let v = Var::from_tensor(&t1(&[1.0, 2.0]))?;
    let old = t1(&[0.5, 2.0]);
    let ret = t1(&[2.0, 1.0]);
    let l = ppo::value_loss(v.as_tensor(), &old, &ret, Some(0.2))?;
    assert!(close(l.to_scalar::<f32>()? as f64, 0.6725, 1e-6));
    let l0 = ppo::value_loss(v.as_tensor(), &old, &ret, None)?;
    assert!(close(l0.to_scalar::<f32>()? as f64, 0.5, 1e-6));
    // s0's loss comes from the clipped branch, which is flat in V: its gradient is 0.
    // s1: d/dV ½·mean((V−R)²) = (V − R)/2 = 0.5.
    let g = l.backward()?;
    let gv = g.get(v.as_tensor()).unwrap().to_vec1::<f32>()?;
    assert!(
        close(gv[0] as f64, 0.0, 1e-7) && close(gv[1] as f64, 0.5, 1e-6),
        "{gv:?}"
    );
    Ok(())
}

#[test]
fn discriminator_loss_eq_3() -> candle_core::Result<()> {
    // Policy logits [0, 2] (D says 1 on policy), expert logit [−1] (D says 0 on expert).
    // −E_π ln σ(z) = mean(softplus(0), softplus(−2)) = (0.693147 + 0.126928)/2 = 0.410038
    // −E_E ln(1 − σ(z)) = softplus(−1) = 0.313262
    // L_D = 0.723299 (python: (log1p(exp(0)) + log1p(exp(-2)))/2 + log1p(exp(-1)))
    let l = gail::discriminator_loss(&t1(&[0.0, 2.0]), &t1(&[-1.0]))?;
    assert!(close(l.to_scalar::<f32>()? as f64, 0.7232993, 1e-6));
    Ok(())
}

#[test]
fn gradient_penalty_on_a_linear_discriminator() -> candle_core::Result<()> {
    // D = σ(w·x), w = (3, 4): ∂D/∂x = D(1 − D)·w, ‖w‖ = 5.
    // x = (0, 0): D = 0.5, ‖∇‖ = 0.25·5 = 1.25, (1.25 − 1)² = 0.0625
    // x = (1, 0): z = 3, D(1−D) = 0.0451767, ‖∇‖ = 0.2258833, (‖∇‖ − 1)² = 0.5992563
    // mean = 0.3308782 (python, with the 1e-7 inside the square root).
    let mut rng = Rng::new(0);
    let net = Mlp::new(2, &[], 1, 1.0, &mut rng)?;
    net.layers()[0]
        .w
        .set(&Tensor::from_slice(&[3.0f32, 4.0], (2, 1), &Device::Cpu)?)?;
    let x = Tensor::from_slice(&[0.0f32, 0.0, 1.0, 0.0], (2, 2), &Device::Cpu)?;
    let gp = gail::gradient_penalty(&net, &x)?;
    assert!(close(gp.to_scalar::<f32>()? as f64, 0.3308782, 1e-5));
    Ok(())
}

#[test]
fn gradient_penalty_is_differentiable_in_the_weights() -> candle_core::Result<()> {
    // The penalty must move D's weights (candle has no double backward; the input gradient
    // is built from tensor ops). Compare its weight gradient with finite differences.
    let mut rng = Rng::new(5);
    let net = Mlp::new(3, &[4], 1, 1.0, &mut rng)?;
    let x = Tensor::from_slice(&[0.2f32, -0.4, 0.9, 1.0, 0.1, -0.3], (2, 3), &Device::Cpu)?;
    let gp = gail::gradient_penalty(&net, &x)?;
    let grads = gp.backward()?;
    let w = &net.layers()[0].w;
    let g = grads
        .get(w.as_tensor())
        .unwrap()
        .flatten_all()?
        .to_vec1::<f32>()?;
    let base = w.as_tensor().flatten_all()?.to_vec1::<f32>()?;
    let h = 1e-3f32;
    for idx in [0usize, 5, 11] {
        let mut p = base.clone();
        p[idx] += h;
        w.set(&Tensor::from_vec(p.clone(), (3, 4), &Device::Cpu)?)?;
        let up = gail::gradient_penalty(&net, &x)?.to_scalar::<f32>()?;
        p[idx] -= 2.0 * h;
        w.set(&Tensor::from_vec(p, (3, 4), &Device::Cpu)?)?;
        let down = gail::gradient_penalty(&net, &x)?.to_scalar::<f32>()?;
        w.set(&Tensor::from_vec(base.clone(), (3, 4), &Device::Cpu)?)?;
        let fd = (up - down) / (2.0 * h);
        assert!(
            (fd - g[idx]).abs() < 2e-3,
            "weight {idx}: fd {fd} vs {}",
            g[idx]
        );
    }
    Ok(())
}

#[test]
fn imitation_reward_eq_6_and_ml_agents_form() {
    // logit 0 ⇒ D = 0.5: ln(1 − 0.5) = −0.693147; −ln(0.5) = +0.693147.
    assert!(close(
        gail::imitation_reward(0.0, gail::RewardForm::Log1mD) as f64,
        -std::f64::consts::LN_2,
        1e-5
    ));
    assert!(close(
        gail::imitation_reward(0.0, gail::RewardForm::MlAgents) as f64,
        std::f64::consts::LN_2,
        1e-5
    ));
    // Expert-looking (D → 0, logit −10) earns more than policy-looking (logit +10), both forms.
    for f in [gail::RewardForm::Log1mD, gail::RewardForm::MlAgents] {
        assert!(gail::imitation_reward(-10.0, f) > gail::imitation_reward(10.0, f));
    }
    // ε keeps it finite when D rounds to 1: ln(1e-7) = −16.118.
    let r = gail::imitation_reward(100.0, gail::RewardForm::Log1mD);
    assert!(r.is_finite() && close(r as f64, -16.118, 1e-2), "{r}");
}

#[test]
fn gaussian_log_prob_and_entropy() -> candle_core::Result<()> {
    // μ = (0, 1), σ = (1, 2), a = (1, 0):
    // ln p = [−½·1² − ln 1 − ½ ln 2π] + [−(0 − 1)²/(2·4) − ln 2 − ½ ln 2π]
    //      = −1.4189385 + (−0.125 − 0.6931472 − 0.9189385) = −3.1560242
    // H = 2·(½ + ½ ln 2π) + ln 1 + ln 2 = 3.5310242
    let mean = Tensor::from_slice(&[0.0f32, 1.0], (1, 2), &Device::Cpu)?;
    let log_std = t1(&[0.0, 2f32.ln()]);
    let a = Tensor::from_slice(&[1.0f32, 0.0], (1, 2), &Device::Cpu)?;
    let lp = gaussian::log_prob(&mean, &log_std, &a)?.to_vec1::<f32>()?;
    assert!(close(lp[0] as f64, -3.1560242, 1e-5));
    let s = gaussian::log_prob_scalar(&[0.0, 1.0], &[0.0, 2f32.ln()], &[1.0, 0.0]);
    assert!(close(s, -3.1560242, 1e-5));
    let h = gaussian::entropy(&log_std)?.to_scalar::<f32>()?;
    assert!(close(h as f64, 3.5310242, 1e-5));
    // Bounding is a clip applied to the environment's copy of the sample only.
    assert_eq!(gaussian::bound(1.7), 1.0);
    assert_eq!(gaussian::bound(-3.0), -1.0);
    assert_eq!(gaussian::bound(0.25), 0.25);
    Ok(())
}

#[test]
fn reward_mix_eq_5() {
    // r_im = −0.5, r_ex = 10: β = 0 → 10; β = 0.1 → 0.1·(−0.5) + 0.9·10 = 8.95; β = 1 → −0.5.
    assert!(close(
        iadrl::augmented_reward(0.0, -0.5, 10.0) as f64,
        10.0,
        1e-6
    ));
    assert!(close(
        iadrl::augmented_reward(0.1, -0.5, 10.0) as f64,
        8.95,
        1e-5
    ));
    assert!(close(
        iadrl::augmented_reward(1.0, -0.5, 10.0) as f64,
        -0.5,
        1e-6
    ));
    // GAIL forces β = 1 and PPO β = 0 whatever the config says; IADRL keeps the config's.
    use coalition_worker::rl::Algorithm;
    assert_eq!(Algorithm::Gail.effective_beta(0.1), 1.0);
    assert_eq!(Algorithm::Ppo.effective_beta(0.1), 0.0);
    assert_eq!(Algorithm::Iadrl.effective_beta(0.3), 0.3);
}

#[test]
fn bc_loss_is_the_gaussian_nll() -> candle_core::Result<()> {
    // With σ = 1 and μ = a_E the NLL per row is A·½ ln 2π = 2·0.9189385 = 1.837877.
    let m = Tensor::from_slice(&[0.3f32, -0.2], (1, 2), &Device::Cpu)?;
    let l = bc::bc_loss(&m, &t1(&[0.0, 0.0]), &m)?.to_scalar::<f32>()?;
    assert!(close(l as f64, 1.837877, 1e-5));
    // Action error uses the bounded mean: clip(1.5) = 1 vs 0 → 1; 0.5 vs 0.5 → 0; mean 0.5.
    assert!(close(bc::action_mse(&[1.5, 0.5], &[0.0, 0.5]), 0.5, 1e-9));
    Ok(())
}
