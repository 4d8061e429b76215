import torch

from refiner.wavelet_kan import (ResidualNorm, WaveletKANLayer, WaveletKANLayerLiteral, mexican_hat,
                                 scale_regulariser)


def eq3_loop(x, a, bias, mu, s, b):
    """Eq. 3 by explicit loops: z_j = sum_i [a_ij x_i + sum_m b_ijm psi((x_i - mu_ijm) / s_ijm)] + bias_j.

    a: (out, in); mu, s, b: (out, in, atoms).
    """
    B, n_in = x.shape
    n_out, _, M = mu.shape
    z = torch.zeros(B, n_out, dtype=x.dtype)
    for k in range(B):
        for j in range(n_out):
            acc = bias[j].clone()
            for i in range(n_in):
                acc = acc + a[j, i] * x[k, i]
                for m in range(M):
                    u = (x[k, i] - mu[j, i, m]) / s[j, i, m]
                    acc = acc + b[j, i, m] * (1 - u * u) * torch.exp(-0.5 * u * u)
            z[k, j] = acc
    return z


def test_mexican_hat_shape():
    u = torch.tensor([0.0, 1.0, -1.0, 3.0])
    assert torch.allclose(mexican_hat(u), torch.tensor([1.0, 0.0, 0.0, -8.0 * torch.exp(torch.tensor(-4.5))]))


def test_literal_layer_equals_naive_loop():
    torch.manual_seed(0)
    lit = WaveletKANLayerLiteral(5, 3, atoms=4).double()
    with torch.no_grad():
        lit.mu.add_(torch.randn_like(lit.mu) * 0.3)
        lit.raw_scale.add_(torch.randn_like(lit.raw_scale) * 0.3)
    x = torch.randn(4, 5, dtype=torch.float64)
    ref = eq3_loop(x, lit.linear.weight, lit.linear.bias, lit.mu, lit.scale, lit.b)
    assert torch.allclose(lit(x), ref, atol=1e-12)


def test_fast_layer_equals_literal_with_tied_atoms_and_naive_loop():
    torch.manual_seed(1)
    fast = WaveletKANLayer(6, 4, atoms=3).double()
    with torch.no_grad():
        fast.mu.add_(torch.randn_like(fast.mu) * 0.2)
    lit = WaveletKANLayerLiteral.from_fast(fast)
    x = torch.randn(7, 6, dtype=torch.float64)
    assert torch.allclose(fast(x), lit(x), atol=1e-12)
    b = fast.b.reshape(6, 3, 4).permute(2, 0, 1)
    ref = eq3_loop(x, fast.linear.weight, fast.linear.bias, fast.mu.expand(4, -1, -1), fast.scale.expand(4, -1, -1), b)
    assert torch.allclose(fast(x), ref, atol=1e-12)


def test_gradcheck_float64():
    torch.manual_seed(2)
    for layer in (WaveletKANLayer(3, 2, atoms=2).double(), WaveletKANLayerLiteral(3, 2, atoms=2).double()):
        x = torch.randn(4, 3, dtype=torch.float64, requires_grad=True)
        params = [p for p in layer.parameters()]
        assert torch.autograd.gradcheck(lambda x, *ps: layer(x), (x, *params), eps=1e-6, atol=1e-6)


def test_scale_regulariser_penalises_only_small_scales():
    layer = WaveletKANLayer(4, 2, atoms=4)
    assert scale_regulariser(layer, s_ref=0.2).item() == 0.0  # initial scales 0.75
    with torch.no_grad():
        layer.raw_scale.fill_(-8.0)  # scales -> s_min = 0.05
    penalty = scale_regulariser(layer, s_ref=0.2)
    assert penalty.item() > 1.0
    penalty.backward()
    assert layer.raw_scale.grad.abs().sum() > 0


def test_no_wavelet_ablation_is_linear():
    layer = WaveletKANLayer(4, 3, wavelet=False)
    x = torch.randn(5, 4)
    assert torch.allclose(layer(2 * x) - layer.linear.bias, 2 * (layer(x) - layer.linear.bias), atol=1e-5)


def test_residual_norm_keeps_width():
    block = ResidualNorm(WaveletKANLayer(8, 8), 8)
    y = block(torch.randn(3, 8))
    assert y.shape == (3, 8) and torch.allclose(y.mean(dim=1), torch.zeros(3), atol=1e-5)
