/* ----------------------------------------------------------------------
   cotton-calib: body-level rolling friction for LIGGGHTS 3.8 (a contact model added to the source build
   by scripts/build-superquadric.sh). Licensed like LIGGGHTS, GNU GPL version 2 or later.

   rolling_friction body_cdt  --  EDEM's "standard rolling friction": at every contact each body gets the
   torque

       tau_i = - mu_r * Fn * R_i * w_i / |w_i|

   opposing its *own* angular velocity w_i, with the lever R_i = distance from the body's centre of mass to
   the contact point (superquadrics; for spheres their radius). LIGGGHTS' own cdt uses the relative angular
   velocity and the contact's reduced radius, so a body rolling or tumbling together with its neighbour is
   not resisted and the lever of a long stem is far shorter than EDEM's; this model makes the paper's
   coefficient mean what it means in EDEM. The torque is capped at I_min |w_i| / dt (what stops the body in
   one step), so it never reverses a body's spin and a body at rest feels none (no jitter of a settled heap).
   The torsional part (along the contact normal) is removed, as in cdt.
   Property: coefficientRollingFriction (peratomtypepair), as for cdt.
------------------------------------------------------------------------- */

#ifdef ROLLING_MODEL
ROLLING_MODEL(ROLLING_BODY_CDT,body_cdt,7)
#else
#ifndef ROLLING_MODEL_BODY_CDT_H_
#define ROLLING_MODEL_BODY_CDT_H_
#include "contact_models.h"
#include "rolling_model_base.h"
#include <algorithm>
#include <cmath>
#include "atom.h"
#include "update.h"
#include "math_extra_liggghts.h"

namespace LIGGGHTS {
namespace ContactModels
{
  using namespace LAMMPS_NS;

  template<>
  class RollingModel<ROLLING_BODY_CDT> : public RollingModelBase {
  public:
    RollingModel(LAMMPS * lmp, IContactHistorySetup * hsetup, class ContactModelBase * c) :
        RollingModelBase(lmp, hsetup, c), coeffRollFrict(NULL), torsion_torque(false)
    {}

    void registerSettings(Settings& settings)
    {
      settings.registerOnOff("torsionTorque", torsion_torque, false);
    }

    inline void postSettings(IContactHistorySetup *, ContactModelBase *) {}

    void connectToProperties(PropertyRegistry & registry)
    {
      registry.registerProperty("coeffRollFrict", &MODEL_PARAMS::createCoeffRollFrict);
      registry.connect("coeffRollFrict", coeffRollFrict, "rolling_model body_cdt");
      if(force->cg_active())
        error->cg(FLERR, "rolling model body_cdt");
    }

    void surfacesIntersect(SurfacesIntersectData & sidata, ForceData & i_forces, ForceData & j_forces)
    {
      const double rmu = coeffRollFrict[sidata.itype][sidata.jtype];
      if(rmu <= 0.0) return;
      const double Fn = sidata.kn * sidata.deltan;
      if(Fn <= 0.0) return;
      body_torque(sidata, sidata.i, sidata.radi, rmu * Fn, i_forces.delta_torque);
      if(!sidata.is_wall)
        body_torque(sidata, sidata.j, sidata.radj, rmu * Fn, j_forces.delta_torque);
    }

    void beginPass(SurfacesIntersectData&, ForceData&, ForceData&) {}
    void endPass(SurfacesIntersectData&, ForceData&, ForceData&) {}
    void surfacesClose(SurfacesCloseData&, ForceData&, ForceData&) {}

  private:
    // add -min(muFn * R, I |w| / dt) * w/|w| (torsion about the contact normal removed) to torque
    void body_torque(const SurfacesIntersectData & sidata, const int ip, const double rad, const double muFn,
                     double * torque)
    {
      const double * const w = atom->omega[ip];
      const double wmag = sqrt(w[0]*w[0] + w[1]*w[1] + w[2]*w[2]);
      if(wmag <= 0.0) return;
      double lever = rad;
#ifdef NONSPHERICAL_ACTIVE_FLAG
      if(sidata.is_non_spherical) {
        const double * const x = atom->x[ip];
        const double d0 = sidata.contact_point[0] - x[0];
        const double d1 = sidata.contact_point[1] - x[1];
        const double d2 = sidata.contact_point[2] - x[2];
        lever = sqrt(d0*d0 + d1*d1 + d2*d2);
      }
#endif
      double inertia_min = 0.4 * atom->rmass[ip] * rad * rad;
#ifdef SUPERQUADRIC_ACTIVE_FLAG
      if(atom->superquadric_flag && atom->inertia)
        inertia_min = std::min(atom->inertia[ip][0], std::min(atom->inertia[ip][1], atom->inertia[ip][2]));
#endif
      const double tmag = std::min(muFn * lever, inertia_min * wmag / update->dt);
      double t[3] = { -tmag * w[0] / wmag, -tmag * w[1] / wmag, -tmag * w[2] / wmag };
      if(!torsion_torque) {
        const double tn = t[0]*sidata.en[0] + t[1]*sidata.en[1] + t[2]*sidata.en[2];
        t[0] -= tn * sidata.en[0];
        t[1] -= tn * sidata.en[1];
        t[2] -= tn * sidata.en[2];
      }
      torque[0] += t[0];
      torque[1] += t[1];
      torque[2] += t[2];
    }

    double ** coeffRollFrict;
    bool torsion_torque;
  };
}
}
#endif // ROLLING_MODEL_BODY_CDT_H_
#endif
