"""Where the project's models live and how a Parser finds them offline."""

from pathlib import Path

from pydrake.multibody.parsing import Parser

from drake_pns import layout

MODELS_DIR = Path(__file__).resolve().parents[2] / "models"
PACKAGE_XML = MODELS_DIR / "package.xml"

TABLE = "table.sdf"
PUCK = layout.PUCK.model_file
BOX = layout.BOX.model_file
PLANAR_PUSHER = "planar_pusher.sdf"
IIWA = "iiwa14_pusher.sdf"
CARTPOLE = "cartpole.sdf"


class ModelFileError(FileNotFoundError):
    """A model file the scene needs is missing."""


def model_path(name):
    path = MODELS_DIR / name
    if not path.is_file():
        raise ModelFileError(f"model file {path} is missing (expected in {MODELS_DIR})")
    return path


def MakeParser(plant):
    """A Parser that resolves package://drake_pns/... to models/ (never downloads)."""
    parser = Parser(plant)
    model_path("package.xml")
    parser.package_map().AddPackageXml(str(PACKAGE_XML))
    return parser


def AddModel(parser, name):
    """Parse one of our model files; returns its model instance."""
    (instance,) = parser.AddModels(str(model_path(name)))
    return instance
