import jax
import matplotlib.image as mpimg

from fem_jax.mesh import StructuredMesh
from pdns_jax.analysis.plot import plot_design
from pdns_jax.design.genotype import DesignSpace, random_population
from pdns_jax.design.geometry import rectangle_minus_discs
from pdns_jax.design.phenotype import Rasteriser


def test_plot_design_writes_four_panels(tmp_path):
    bounds = (0.0, 50.0, -18.0, 8.0)
    region = rectangle_minus_discs(bounds, [(28.0, -18.0, 18.0)])
    space = DesignSpace.with_fixed_points(16, bounds, [(0.0, 8.0), (0.0, -6.0)], th_max=3.0)
    rast = Rasteriser(StructuredMesh(50, 20, 50.0, 26.0, 0.0, -18.0), region)
    pop = random_population(jax.random.key(0), space, 1, 10)
    path = tmp_path / "design.png"
    fig = plot_design(pop.nodes[0], pop.alive[0], space, rast, region, path=path)
    titles = [ax.get_title(loc="left") for ax in fig.axes]
    assert [t[0] for t in titles if t] == ["A", "B", "C", "D"]
    image = mpimg.imread(path)
    assert image.shape[0] > 200 and image.std() > 0.05  # a picture, not a blank canvas
