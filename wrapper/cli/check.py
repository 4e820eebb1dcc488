from ..scene import load_scene

HELP = "validate a case file and print what the scene will model"


def add_arguments(p):
    p.add_argument("case", help="scene file (TOML)")


def main(args) -> int:
    scene = load_scene(args.case)
    radii, fractions, basis = scene.particles.classes()
    print(f"{args.case}: ok: scene '{scene.name}'")
    print(f"  time step        {scene.timestep:.4g} s = {scene.timestep / scene.rayleigh_time():.3f} "
          f"Rayleigh time ({scene.rayleigh_time():.4g} s); Hertz time {scene.hertz_time():.4g} s "
          f"at {scene.max_impact_speed():.2g} m/s")
    print(f"  skin             {scene.skin:.4g} m")
    print(f"  particle classes " + ", ".join(f"r={r:.4g} m: {f:.3f}" for r, f in zip(radii, fractions))
          + f" (by {basis})")
    print(f"  atom types       " + ", ".join(f"{i + 1}={m}" for i, m in enumerate(scene.material_order())))
    print(f"  stages           " + " -> ".join(scene.stage_names()))
    for k, v in scene.features().items():
        print(f"  {k:<16} {v}")
    return 0
