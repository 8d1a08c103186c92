import torch

from engine.nets.config import get_config
from engine.nets.denoiser import build_model
from engine.nets.pvcnn import devoxelise, voxelise


def test_voxelise_then_devoxelise_reproduces_a_smooth_field():
    generator = torch.Generator().manual_seed(0)
    points = torch.rand(1, 40000, 3, generator=generator) * 1.8 - 0.9
    field = torch.stack([torch.sin(points[..., 0] * 2), points[..., 1] * points[..., 2]], dim=-1)
    back = devoxelise(voxelise(field, points, 16), points)
    error = (back - field).abs().mean().item()
    assert error < 0.03, error
    # A field that is not smooth at the voxel scale is not reproduced: the check has teeth.
    rough = torch.sin(points * 60).sum(dim=-1, keepdim=True)
    assert (devoxelise(voxelise(rough, points, 16), points) - rough).abs().mean() > 0.5


def test_voxelise_is_a_mean_per_voxel():
    points = torch.tensor([[[-0.99, -0.99, -0.99], [-0.98, -0.98, -0.98], [0.99, 0.99, 0.99]]])
    features = torch.tensor([[[1.0], [3.0], [5.0]]])
    grid = voxelise(features, points, 4)
    assert grid[0, 0, 0, 0, 0].item() == 2.0 and grid[0, 0, 3, 3, 3].item() == 5.0
    assert grid.sum().item() == 7.0


def test_gradients_reach_the_encoder_through_the_projection():
    config = get_config("aim2pc", width=16, voxel_resolution=8, blocks=2, feature_channels=4, condition_size=56)
    model = build_model(config)
    for parameter in model.network.head[-1].parameters():  # zero-initialised: open the path for the test
        torch.nn.init.normal_(parameter, std=0.1)
    image, mask = torch.rand(2, 3, 224, 224), torch.ones(2, 1, 224, 224)
    points = torch.rand(2, 256, 3) - 0.5
    camera = torch.tensor([[0.0, 0.0, 2.5], [0.1, 0.0, 2.5]])
    maps = model.condition_maps(image, mask, mask, mask)
    model(points, torch.tensor([3, 30]), maps, camera, torch.tensor([150.0, 250.0])).pow(2).sum().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in model.encoder.parameters())


def test_encoder_loads_local_weights_and_refuses_a_wrong_file(tmp_path):
    import pytest

    from engine.errors import EngineError
    from engine.nets.pvcnn import ImageEncoder

    source, target = ImageEncoder(4, 56), ImageEncoder(4, 56)
    torch.save(source.state_dict(), tmp_path / "encoder.pt")
    target.load_local_weights(tmp_path / "encoder.pt")
    for key, value in source.state_dict().items():
        assert torch.equal(target.state_dict()[key], value)
    torch.save(ImageEncoder(8, 56).state_dict(), tmp_path / "other.pt")
    with pytest.raises(EngineError, match="do not fit"):
        target.load_local_weights(tmp_path / "other.pt")
