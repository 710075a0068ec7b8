# A Ray cluster for dexsafe on KubeRay (>= 1.5.1 for authOptions): a head that schedules nothing itself (num-cpus 0:
# the sweep driver, GCS and dashboard only) and an autoscaling group of rollout-worker pods.
#
# A sweep trial asks for one placement group: a bundle of the sweep's `learner_cpus` (0 by default) for its learner,
# and one bundle of `rollout.worker_cpus` (1) per rollout worker (`rollout.num_workers`, 2). A bundle never spans
# pods, so a worker pod must offer at least one worker bundle; 2 CPUs hold a whole default trial.
# tests/deploy/test_manifests.py checks these numbers, the image and the Ray version against the project.
#
#   kubectl apply -f deploy/k8s/shared-storage.yaml -f deploy/k8s/raycluster.yaml
apiVersion: ray.io/v1
kind: RayCluster
metadata:
  name: dexsafe
spec:
  rayVersion: "2.61.0"
  # Ray 2.61 authenticates every cluster with a token: the operator creates a Secret with a random token and gives
  # it to every Ray container (RAY_AUTH_MODE, RAY_AUTH_TOKEN).
  authOptions:
    mode: token
  enableInTreeAutoscaling: true
  autoscalerOptions:
    upscalingMode: Default
    idleTimeoutSeconds: 300
  headGroupSpec:
    rayStartParams:
      num-cpus: "0"
      dashboard-host: "0.0.0.0"
    template:
      spec:
        containers:
          - name: ray-head
            image: dexsafe:0.1.0
            securityContext:
              runAsNonRoot: true
              runAsUser: 1000
            env:
              - name: DEXSAFE_CACHE
                value: /shared/cache
            resources:
              requests:
                cpu: "2"
                memory: 6Gi
              limits:
                cpu: "2"
                memory: 6Gi
            ports:
              - containerPort: 6379
                name: gcs-server
              - containerPort: 8265
                name: dashboard
              - containerPort: 10001
                name: client
            volumeMounts:
              - name: shared
                mountPath: /shared
        volumes:
          - name: shared
            persistentVolumeClaim:
              claimName: dexsafe-shared
  workerGroupSpecs:
    - groupName: rollout
      # At least one pod at all times: `dexsafe sweep` refuses a trial larger than the CPUs the cluster has when it
      # starts; the autoscaler adds pods while trials wait for their placement groups.
      replicas: 1
      minReplicas: 1
      maxReplicas: 8
      rayStartParams:
        num-cpus: "2"
      template:
        spec:
          containers:
            - name: ray-worker
              image: dexsafe:0.1.0
              securityContext:
                runAsNonRoot: true
                runAsUser: 1000
              env:
                - name: DEXSAFE_CACHE
                  value: /shared/cache
              resources:
                requests:
                  cpu: "2"
                  memory: 4Gi
                limits:
                  cpu: "2"
                  memory: 4Gi
              volumeMounts:
                - name: shared
                  mountPath: /shared
          volumes:
            - name: shared
              persistentVolumeClaim:
                claimName: dexsafe-shared
