"""``python -m sims.scenes``: regenerate sims/scenes/<course>.xml from the course data."""

from sims.scenes.courses import write_scenes

if __name__ == "__main__":
    for path in write_scenes():
        print("wrote", path)
