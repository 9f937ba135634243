"""Build a KITTI tracking folder in a tmp dir out of symlinks to the real files (never copies
the licensed data into the repository)."""
from pathlib import Path


def make_kitti_tree(dst, kitti_root, stand_in_calib=(), first_frame_only=False):
    """``dst/{label_02, calib, velodyne}`` linking to ``kitti_root``.

    ``stand_in_calib``: sequence numbers whose ``calib/SSSS.txt`` links to the real 0000.txt
    (only 0000's calibration is in the shared data; fine for label counts, not for geometry).
    ``first_frame_only``: write ``label_02/0000.txt`` with only frame 0's lines (so every
    tracklet is one frame whose scan exists) instead of linking the label folder.
    """
    dst, kitti_root = Path(dst), Path(kitti_root)
    (dst / 'calib').mkdir(parents=True)
    (dst / 'velodyne' / '0000').mkdir(parents=True)
    (dst / 'calib' / '0000.txt').symlink_to(kitti_root / 'calib' / '0000.txt')
    for seq in stand_in_calib:
        if seq != 0:
            (dst / 'calib' / f'{seq:04d}.txt').symlink_to(kitti_root / 'calib' / '0000.txt')
    for scan in (kitti_root / 'velodyne' / '0000').glob('*.bin'):
        (dst / 'velodyne' / '0000' / scan.name).symlink_to(scan)
    if first_frame_only:
        (dst / 'label_02').mkdir()
        lines = (kitti_root / 'label_02' / '0000.txt').read_text().splitlines(keepends=True)
        (dst / 'label_02' / '0000.txt').write_text(''.join(l for l in lines if l.split()[0] == '0'))
    else:
        (dst / 'label_02').symlink_to(kitti_root / 'label_02')
    return dst
