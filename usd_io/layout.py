"""Where things live in avatarbake's USD namespace (shared by every layer).

All layers share one root prim, so asset.usda can compose them by sublayering and a
physics or bake layer can `over` exactly the prims another layer defined.

    /Avatar                              Xform, kind=component (defaultPrim of every layer)
        Body                             SkelRoot (rig) or Xform (per-frame meshes)
            Skeleton                     Skeleton (rig only)
            Animation                    SkelAnimation (rig only)
            BodyMesh                     Mesh (skinned, or with time-sampled points)
        Garment                          Mesh with GarmentPhysicsAPI
            attachment                   GeomSubset, elementType=point
        Materials                        Scope
            GarmentPhysicsMaterial       Material with UsdPhysics.MaterialAPI
        Gaussians                        Xform
            Body                         ParticleField3DGaussianSplat bound to BodyMesh
            Garment                      ParticleField3DGaussianSplat bound to Garment
"""
from pxr import Sdf

ROOT_NAME = "Avatar"
ROOT = Sdf.Path(f"/{ROOT_NAME}")
BODY = ROOT.AppendChild("Body")
SKELETON = BODY.AppendChild("Skeleton")
ANIMATION = BODY.AppendChild("Animation")
BODY_MESH = BODY.AppendChild("BodyMesh")
GARMENT = ROOT.AppendChild("Garment")
ATTACHMENT_SUBSET = GARMENT.AppendChild("attachment")
MATERIALS = ROOT.AppendChild("Materials")
GARMENT_PHYSICS_MATERIAL = MATERIALS.AppendChild("GarmentPhysicsMaterial")
GAUSSIANS = ROOT.AppendChild("Gaussians")
BODY_SPLATS = GAUSSIANS.AppendChild("Body")
GARMENT_SPLATS = GAUSSIANS.AppendChild("Garment")

# Which mesh each splat set is bound to (its binding primvars index that mesh's faces).
SPLAT_PARENT_MESH = {"body": BODY_MESH, "garment": GARMENT}
SPLAT_PRIM = {"body": BODY_SPLATS, "garment": GARMENT_SPLATS}
