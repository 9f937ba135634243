from .cross_fpn import CrossFPN

__all__ = {
    'CrossFPN': CrossFPN,
}
