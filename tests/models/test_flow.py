import numpy as np
import pytest
import torch

from exotraj.models import flow


def test_interpolate_and_target():
    x, y = torch.zeros(2, 3, 4), torch.ones(2, 3, 4)
    t = torch.tensor([0.0, 0.25])
    xt = flow.interpolate(x, y, t)
    assert torch.allclose(xt[0], x[0]) and torch.allclose(xt[1], torch.full((3, 4), 0.25))
    assert torch.equal(flow.target_velocity(x, y), y - x)


def test_sample_t_logit_normal():
    g = torch.Generator().manual_seed(0)
    t = flow.sample_t(20000, g)
    assert (t > 0).all() and (t < 1).all()
    assert abs(float(t.median()) - 0.5) < 0.02
    z = torch.logit(t)
    assert abs(float(z.std()) - 1.0) < 0.03


def test_fastfm_loss_equals_formula_on_hand_case():
    # field v(x, t) = a * x + t (elementwise), a fixed number
    a = 0.5
    x = torch.tensor([[[1.0, -1.0], [0.0, 2.0]]])           # B=1, T=2, C=2
    y = torch.tensor([[[3.0, 1.0], [1.0, 0.0]]])
    t = torch.tensor([0.25])

    def v(z, tt):
        return a * z + tt.view(-1, 1, 1)

    def v_pair(xt, tt, x0, t0):
        return v(xt, tt), (None if t0 is None else v(x0, t0))

    for alpha in (0.0, 1.0, 2.5):
        loss, fm, os_ = flow.fastfm_loss(v_pair, x, y, t, alpha)
        xn, yn = x.numpy()[0], y.numpy()[0]
        xt = 0.75 * xn + 0.25 * yn
        fm_ref = np.mean((a * xt + 0.25 - (yn - xn)) ** 2)
        yhat = xn + (a * xn + 0.0)                           # one-step jump: x + v(x, t=0)
        os_ref = np.mean((yn - yhat) ** 2) if alpha > 0 else 0.0
        assert float(fm) == pytest.approx(fm_ref, rel=1e-6)
        assert float(os_) == pytest.approx(os_ref, rel=1e-6)
        assert float(loss) == pytest.approx(fm_ref + alpha * os_ref, rel=1e-6)


def test_one_step_evaluates_field_at_t0():
    seen = []

    def v(z, tt):
        seen.append(tt.clone())
        return torch.ones_like(z)

    x = torch.zeros(3, 2, 4)
    y = flow.one_step(v, x)
    assert torch.equal(y, torch.ones_like(x)) and torch.equal(seen[0], torch.zeros(3))
    assert flow.JUMP_T == 0.0


def test_euler_equals_repeated_single_steps():
    torch.manual_seed(0)
    W = torch.randn(4, 4)

    def v(z, tt):
        return torch.tanh(z @ W) + tt.view(-1, 1, 1) ** 2

    x0 = torch.randn(2, 5, 4)
    for T in (1, 3, 10):
        z = x0.clone()
        for i in range(T):
            t = torch.full((2,), i / T)
            z = z + (1.0 / T) * v(z, t)
        assert torch.allclose(flow.euler(v, x0, T), z, atol=1e-6)
    assert torch.allclose(flow.euler(v, x0, 1), flow.one_step(v, x0))
    with pytest.raises(ValueError):
        flow.euler(v, x0, 0)


def test_euler_exact_for_straight_path():
    # with the exact field v = y - x0 (constant), any NFE lands on y
    x0, y = torch.randn(2, 3, 4), torch.randn(2, 3, 4)
    v = lambda z, tt: y - x0
    for T in (1, 4):
        assert torch.allclose(flow.euler(v, x0, T), y, atol=1e-5)
