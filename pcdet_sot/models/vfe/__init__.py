from .pillar_vfe import PillarVFE
from .pyramid_pillar_vfe import PyramidPillarVFE
from .vfe_template import VFETemplate

__all__ = {
    'VFETemplate': VFETemplate,
    'PillarVFE': PillarVFE,
    'PyramidPillarVFE': PyramidPillarVFE,
}
