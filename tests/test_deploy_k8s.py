"""deploy/k8s without a cluster: the core kinds validated (strictly) against the Kubernetes
schemas of kubernetes-validate, the KubeRay kinds against the CRD schemas kept in
deploy/k8s/crds (unknown fields refused), every pod template as a core PodTemplateSpec,
and the names the manifests share (Secret keys, Service, claim, cluster) consistent."""

from pathlib import Path

import jsonschema
import kubernetes_validate
import pytest
import yaml
from test_deploy import _help

K8S = Path(__file__).resolve().parents[1] / "deploy" / "k8s"
VERSION = "1.31.0"  # KubeRay 1.5 supports 1.25+; 1.31 is the oldest with every field these use
SECRET, SECRET_KEYS = "codesharp-secrets", {"archive-token", "db-password"}


def _documents() -> list[dict]:
    kustomization = yaml.safe_load((K8S / "kustomization.yaml").read_text())
    return [doc for name in kustomization["resources"] for doc in yaml.safe_load_all((K8S / name).read_text()) if doc]


def _crds() -> dict[str, dict]:
    crds = [yaml.safe_load(path.read_text()) for path in sorted((K8S / "crds").glob("*.yaml"))]
    return {crd["spec"]["names"]["kind"]: crd for crd in crds}


def _pod_templates(doc: dict) -> list[dict]:
    spec = doc["spec"]
    if doc["kind"] == "RayCluster":
        return [spec["headGroupSpec"]["template"], *(group["template"] for group in spec.get("workerGroupSpecs", []))]
    if doc["kind"] == "RayJob":
        return [spec[key] for key in ("submitterPodTemplate",) if key in spec]
    return [spec["template"]] if "template" in spec else []


def _unknown_fields(value, schema: dict, where: str = "") -> list[str]:
    """Fields the schema does not declare (a strict API server refuses them)."""
    if schema.get("x-kubernetes-preserve-unknown-fields") or not isinstance(value, dict | list):
        return []
    if isinstance(value, list):
        return [
            f for i, item in enumerate(value) for f in _unknown_fields(item, schema.get("items", {}), f"{where}[{i}]")
        ]
    properties = schema.get("properties")
    if properties is None:
        return []
    found = []
    for key, item in value.items():
        if key in properties:
            found += _unknown_fields(item, properties[key], f"{where}.{key}")
        else:
            found.append(f"{where}.{key}")
    return found


def test_every_manifest_file_is_in_the_kustomization():
    listed = set(yaml.safe_load((K8S / "kustomization.yaml").read_text())["resources"])
    assert listed == {p.name for p in K8S.glob("*.yaml")} - {"kustomization.yaml"}


def test_core_kinds_and_the_crds_hold_against_the_kubernetes_schemas():
    core = [doc for doc in _documents() if not doc["apiVersion"].startswith("ray.io/")]
    assert {doc["kind"] for doc in core} == {"Service", "StatefulSet", "Deployment", "PersistentVolumeClaim"}
    for doc in [*core, *_crds().values()]:
        kubernetes_validate.validate(doc, VERSION, strict=True)


def test_kuberay_kinds_hold_against_their_crd_schemas_and_their_pods_against_the_core_ones():
    crds, rays = _crds(), [doc for doc in _documents() if doc["apiVersion"].startswith("ray.io/")]
    assert {doc["kind"] for doc in rays} == {"RayCluster", "RayJob"}
    for doc in rays:
        (version,) = [v for v in crds[doc["kind"]]["spec"]["versions"] if f"ray.io/{v['name']}" == doc["apiVersion"]]
        schema = version["schema"]["openAPIV3Schema"]
        jsonschema.validate(doc, schema)
        assert _unknown_fields(doc, schema) == [], doc["kind"]
        for template in _pod_templates(doc):
            kubernetes_validate.validate(
                {"apiVersion": "v1", "kind": "PodTemplate", "metadata": {"name": "t"}, "template": template},
                VERSION,
                strict=True,
            )


def test_a_misspelt_or_mistyped_field_is_caught():
    crds = _crds()
    (cluster,) = [doc for doc in _documents() if doc["kind"] == "RayCluster"]
    schema = crds["RayCluster"]["spec"]["versions"][0]["schema"]["openAPIV3Schema"]
    misspelt = {**cluster, "spec": {**cluster["spec"], "workerGroupSpec": []}}
    assert _unknown_fields(misspelt, schema) == [".spec.workerGroupSpec"]
    mistyped = {
        **cluster,
        "spec": {
            **cluster["spec"],
            "headGroupSpec": {**cluster["spec"]["headGroupSpec"], "rayStartParams": {"num-cpus": 0}},
        },
    }
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(mistyped, schema)
    pod = {
        "apiVersion": "v1",
        "kind": "PodTemplate",
        "metadata": {"name": "t"},
        "template": {"spec": {"containers": [{"name": "c", "image": "i", "securityContxt": {}}]}},
    }
    with pytest.raises(kubernetes_validate.ValidationError):
        kubernetes_validate.validate(pod, VERSION, strict=True)


def test_the_manifests_agree_on_their_names_and_the_run_command_exists():
    import ray

    docs = {(doc["kind"], doc["metadata"]["name"]): doc for doc in _documents()}
    cluster, job = docs["RayCluster", "codesharp"], docs["RayJob", "codesharp-run"]
    assert cluster["spec"]["rayVersion"] == ray.__version__  # the images' Ray
    assert job["spec"]["clusterSelector"] == {"ray.io/cluster": "codesharp"} and job["spec"]["jobId"]
    command = job["spec"]["entrypoint"].split()
    archive = docs["Service", "codesharp-archive"]
    assert f"http://codesharp-archive:{archive['spec']['ports'][0]['port']}" in command
    assert "--resume-if-exists" in command and "/runs/k8s" in command
    text = _help(command)
    assert all(option in text for option in command if option.startswith("--"))
    head = cluster["spec"]["headGroupSpec"]["template"]["spec"]
    claims = {v["persistentVolumeClaim"]["claimName"] for v in head["volumes"] if "persistentVolumeClaim" in v}
    assert claims == {docs["PersistentVolumeClaim", "codesharp-runs"]["metadata"]["name"]}
    assert any(m["mountPath"] == "/runs" for m in head["containers"][0]["volumeMounts"])
    refs = [
        env["valueFrom"]["secretKeyRef"]
        for doc in docs.values()
        for template in _pod_templates(doc)
        for container in template["spec"]["containers"]
        for env in container.get("env", [])
        if "valueFrom" in env
    ]
    assert refs and {r["name"] for r in refs} == {SECRET} and {r["key"] for r in refs} == SECRET_KEYS
    for group in cluster["spec"]["workerGroupSpecs"]:  # where the sandbox checks run
        context = group["template"]["spec"]["containers"][0]["securityContext"]
        assert context["readOnlyRootFilesystem"] and context["capabilities"] == {"drop": ["ALL"]}
        assert context["seccompProfile"] == {"type": "Localhost", "localhostProfile": "codesharp/sandbox.json"}
        assert group["template"]["spec"]["securityContext"]["runAsNonRoot"]
