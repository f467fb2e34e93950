"""Force chains of a demcal run in ParaView.

Loads the three series a run's VtkDumper writes (particles.pvd, forces.pvd, walls.pvd; time =
axial strain) and shows

  * spheres as Sphere glyphs scaled by their `radius` (the glyph source has radius 1, so a scale
    factor of 1 draws every sphere at its true size), not oriented, faint so chains show through;
  * force chains as tubes around the contact lines, radius and colour following `normal_force`
    (Tube filter, Vary Radius = By Scalar: the weakest contact of the step gets the minimum
    radius, the strongest `radius factor` times it; the range is that of the shown step);
  * walls as translucent quads coloured by `normal_stress_kPa`.

Usage (pvbatch renders off screen; pvpython works too with a display):

  pvbatch force_chains.py RUN/vtk                          # last step, interactive if possible
  pvbatch force_chains.py RUN/vtk --step 3 --png step3.png # step 3 of the series (0-based)
  pvbatch force_chains.py RUN/vtk --step peak --png peak.png   # the *_peak.vtp snapshot
  pvbatch force_chains.py RUN/vtk --step -1 --pairs-only --png last.png

From the GUI's Python shell:

  exec(open('/path/to/viz/paraview/force_chains.py').read())
  show_run('/path/to/RUN/vtk', step=-1)
"""

import argparse
import os
import sys

from paraview.simple import *  # noqa: F401,F403 (the ParaView idiom)


def _named(factory, name, **properties):
    """Creates a source/filter, naming it in the pipeline browser where ParaView allows."""
    try:
        return factory(registrationName=name, **properties)
    except TypeError:  # ParaView < 5.9 has no registrationName
        proxy = factory(**properties)
        RenameSource(name, proxy)
        return proxy


def _timesteps(reader):
    times = reader.TimestepValues
    if times is None:
        return []
    if isinstance(times, (int, float)):  # a one-step series comes back as a number
        return [float(times)]
    return [float(t) for t in times]


def _array_range(proxy, association, name):
    data = proxy.PointData if association == 'POINTS' else proxy.CellData
    if name not in data.keys():
        return None
    return data[name].GetRange()


def _readers(folder, step):
    """Returns (particles, forces, walls, time or None) for a series step or a named snapshot."""
    if isinstance(step, str) and not step.lstrip('-').isdigit():
        files = [os.path.join(folder, '%s_%s.vtp' % (kind, step))
                 for kind in ('particles', 'forces', 'walls')]
        for f in files:
            if not os.path.exists(f):
                raise SystemExit('force_chains.py: %s not found' % f)
        readers = [_named(XMLPolyDataReader, os.path.basename(f), FileName=[f]) for f in files]
        return readers + [None]

    files = [os.path.join(folder, kind + '.pvd') for kind in ('particles', 'forces', 'walls')]
    for f in files:
        if not os.path.exists(f):
            raise SystemExit('force_chains.py: %s not found (is %s a demcal vtk folder?)'
                             % (f, folder))
    readers = [_named(PVDReader, os.path.basename(f), FileName=f) for f in files]
    times = _timesteps(readers[0])
    if not times:
        raise SystemExit('force_chains.py: %s lists no step' % files[0])
    k = -1 if step is None else int(step)
    if not -len(times) <= k < len(times):
        raise SystemExit('force_chains.py: step %d out of range: the series has %d steps (0..%d)'
                         % (k, len(times), len(times) - 1))
    return readers + [times[k]]


def show_run(folder, step=None, png=None, pairs_only=False, sphere_opacity=0.15,
             sphere_color_by=None, tube_min_radius_fraction=0.05, tube_radius_factor=10.0,
             resolution=(1600, 1200)):
    """Builds the pipeline for `folder`; saves a screenshot to `png` if given.

    step: series index (0-based, negative from the end, None = last) or a snapshot name
    ('peak'). Tube radii: the weakest contact gets tube_min_radius_fraction x the mean sphere
    radius, the strongest tube_radius_factor times that.
    """
    particles, forces, walls, time = _readers(folder, step)
    view = GetActiveViewOrCreate('RenderView')
    if time is not None:
        scene = GetAnimationScene()
        scene.UpdateAnimationUsingDataTimeSteps()
        scene.AnimationTime = time
        view.ViewTime = time
    for r in (particles, forces, walls):
        r.UpdatePipeline(time if time is not None else 0.0)

    # Spheres.
    spheres = _named(Glyph, 'spheres', Input=particles, GlyphType='Sphere')
    spheres.OrientationArray = ['POINTS', 'No orientation array']
    spheres.ScaleArray = ['POINTS', 'radius']
    spheres.ScaleFactor = 1.0
    spheres.GlyphMode = 'All Points'
    spheres.GlyphType.Radius = 1.0
    spheres.GlyphType.ThetaResolution = 16
    spheres.GlyphType.PhiResolution = 12
    spheres_display = Show(spheres, view)
    spheres_display.Opacity = sphere_opacity
    if sphere_color_by:
        ColorBy(spheres_display, ('POINTS', sphere_color_by))
        spheres_display.RescaleTransferFunctionToDataRange(True, False)
        spheres_display.SetScalarBarVisibility(view, True)
    else:
        ColorBy(spheres_display, None)
        spheres_display.DiffuseColor = [0.75, 0.75, 0.72]
        spheres_display.AmbientColor = [0.75, 0.75, 0.72]

    # Force chains: the contact lines carry normal_force as point data on their own end points.
    chains_input = forces
    if pairs_only:
        keep = _named(Threshold, 'sphere pairs', Input=forces)
        keep.Scalars = ['CELLS', 'wall']
        try:  # ParaView >= 5.10
            keep.LowerThreshold = -1.5
            keep.UpperThreshold = -0.5
            keep.ThresholdMethod = 'Between'
        except AttributeError:
            keep.ThresholdRange = [-1.5, -0.5]
        chains_input = _named(ExtractSurface, 'sphere pair lines', Input=keep)
    radius_range = _array_range(particles, 'POINTS', 'radius') or (1.0, 1.0)
    mean_radius = 0.5 * (radius_range[0] + radius_range[1])
    chains = _named(Tube, 'force chains', Input=chains_input)
    chains.Scalars = ['POINTS', 'normal_force']
    chains.VaryRadius = 'By Scalar'
    chains.Radius = tube_min_radius_fraction * mean_radius
    chains.RadiusFactor = tube_radius_factor
    chains.NumberofSides = 10
    chains.Capping = 1
    chains_display = Show(chains, view)
    ColorBy(chains_display, ('POINTS', 'normal_force'))
    chains_display.RescaleTransferFunctionToDataRange(True, False)
    chains_display.SetScalarBarVisibility(view, True)
    force_lut = GetColorTransferFunction('normal_force')
    force_lut.ApplyPreset('Inferno (matplotlib)', True)

    # Walls.
    walls_display = Show(walls, view)
    ColorBy(walls_display, ('CELLS', 'normal_stress_kPa'))
    walls_display.RescaleTransferFunctionToDataRange(True, False)
    walls_display.Opacity = 0.2
    walls_display.SetScalarBarVisibility(view, False)

    Hide(particles, view)
    Hide(forces, view)
    if pairs_only:
        Hide(chains_input, view)

    # Camera: looking at the sample from a raised corner, axial direction (z) up.
    bounds = walls.GetDataInformation().GetBounds()
    centre = [0.5 * (bounds[2 * i] + bounds[2 * i + 1]) for i in range(3)]
    size = max(bounds[2 * i + 1] - bounds[2 * i] for i in range(3)) or 1.0
    view.CameraFocalPoint = centre
    view.CameraPosition = [centre[0] + 2.2 * size, centre[1] - 2.8 * size, centre[2] + 1.6 * size]
    view.CameraViewUp = [0.0, 0.0, 1.0]
    view.ResetCamera()
    view.OrientationAxesVisibility = 1
    Render(view)

    if png:
        SaveScreenshot(png, view, ImageResolution=list(resolution))
        print('force_chains.py: wrote %s' % png)
    return view


def main(argv):
    parser = argparse.ArgumentParser(
        prog='force_chains.py',
        description='Spheres, force chains and walls of a demcal run (the folder of its .pvd).')
    parser.add_argument('folder', nargs='?', default='.',
                        help='folder with particles.pvd, forces.pvd, walls.pvd (default: .)')
    parser.add_argument('--step', default=None,
                        help='series step, 0-based, negative from the end (default: last); '
                             'or a snapshot name such as "peak"')
    parser.add_argument('--png', default=None, help='save a screenshot of the step to this file')
    parser.add_argument('--pairs-only', action='store_true',
                        help='leave out the sphere-wall contacts')
    parser.add_argument('--sphere-opacity', type=float, default=0.15)
    parser.add_argument('--color-spheres', default=None,
                        help='colour spheres by a point array (e.g. coordination, displacement)')
    parser.add_argument('--resolution', type=int, nargs=2, default=[1600, 1200],
                        metavar=('WIDTH', 'HEIGHT'))
    args = parser.parse_args(argv)
    show_run(args.folder, step=args.step, png=args.png, pairs_only=args.pairs_only,
             sphere_opacity=args.sphere_opacity, sphere_color_by=args.color_spheres,
             resolution=tuple(args.resolution))


if __name__ == '__main__':
    # The GUI's "Run Script" passes no arguments: then only define show_run(), unless the
    # current folder is itself a dump folder.
    if len(sys.argv) > 1 or os.path.exists('particles.pvd'):
        main(sys.argv[1:])
    else:
        print(__doc__)
