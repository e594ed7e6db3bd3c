"""The conventional block's reassociated cross-attention (attending to the tokens themselves) is the same
function of the same parameters as projecting the tokens to keys and values."""

import pytest
import torch

from equiperceiver.nn.conventional import AttentionBlock
from equiperceiver.testing import outputs_and_gradients_per_key_path


@pytest.mark.parametrize("heads", [1, 4])
def test_reassociated_cross_attention_equals_the_projected_one(float64, heads):
    block = AttentionBlock(16, num_heads=heads, context_dim=6, qk_dim=8)
    for p in block.parameters():
        torch.nn.init.normal_(p, std=0.5)
    x = torch.randn(2, 3, 16, requires_grad=True)
    tokens = torch.randn(2, 11, 6, requires_grad=True)
    mask = torch.rand(2, 11) > 0.3
    mask[:, 0] = True
    results = outputs_and_gradients_per_key_path(block, [x, tokens], lambda: block(x, tokens, mask))
    with torch.no_grad():  # the mask both paths get matters
        assert (block(x, tokens, mask) - block(x, tokens)).abs().max() > 1e-3
    # the key bias shifts all logits of a query alike: its gradient is 0
    key_bias = 3 + [n for n, _ in block.named_parameters()].index("to_k.bias")
    assert results["project"][key_bias].abs().max() < 1e-12
    for a, b in zip(results["project"], results["reassociate"], strict=True):
        assert (a - b).abs().max() <= 1e-12


def test_auto_key_path_reassociates_few_queries_to_many_tokens_only():
    block = AttentionBlock(360, num_heads=1, context_dim=346)
    assert block.reassociates(num_queries=64, num_keys=1024)  # the encoder: latents <- pixel tokens
    assert not block.reassociates(num_queries=4096, num_keys=64)  # the decoder: queries <- latents
    assert not AttentionBlock(16, num_heads=2).reassociates(5, 500)  # self-attention always projects
